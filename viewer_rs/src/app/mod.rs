//! The viewer's state and interface. The same `ui` runs in the real window (eframe),
//! offscreen (screenshots, benchmarks) and in the UI tests (egui_kittest), so what the
//! tests see is what a person sees.
//!
//! - `mod.rs`: the state (grouped by concern) and what events and actions do to it;
//! - `form.rs`: the new-session form;
//! - `panels.rs`: top bar, transport, the sessions and library panels;
//! - `grid.rs`: the cells, their layout and input (rating, camera);
//! - `scene.rs`: the GPU instances of each cell (skeletons, trails).

mod form;
mod grid;
mod library;
mod panels;
mod scene;

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use eframe::egui::{self, Color32, Rect};

use crate::client::{self, Command, Connection, Event, Handle, Op, Target};
use crate::error::ViewerError;
use crate::model::{Candidate, Generation};
use crate::pb;
use crate::render::Orbit;
use crate::saved::{self, SavedFile, SavedSession, ServerKey};

pub use form::{EngineKind, NewSession};
pub use grid::{grid_shape, layout_cells};
pub use library::{LibraryView, Preview};
pub use panels::{engine_lines, motion_facts, preparation_line};
pub use scene::TRAIL_COLORS;

pub const BONE_COLOR: [f32; 3] = [0.93, 0.55, 0.17];
/// The window's clear colour is the unrated cells' background, so those cost no fill
/// at all (software rasterisers are fill-bound); panels and gaps paint over it.
pub const CELL_BG: Color32 = Color32::from_rgb(34, 37, 44);

/// The network side and what it says about the connection.
pub struct Net {
    pub client: Handle,
    pub server: String,
    /// Whose saved sessions are shown: the server's identity once it is known (the
    /// URL until then, and for servers without one).
    pub key: ServerKey,
    /// True once the server's identity is settled (`Event::Identity`).
    pub identified: bool,
    pub connection: Connection,
}

/// The session being worked on and the generation on screen.
#[derive(Default)]
pub struct SessionView {
    pub state: Option<pb::SessionState>,
    pub secret: String,
    pub generation: Option<Generation>,
    /// The generation shown before this one (just rated): the best candidate is taken
    /// from it without streaming it again.
    pub previous: Option<Generation>,
    /// generate / edit: 0 = not rated yet (sent as the middle of the scale).
    pub scores: Vec<u32>,
    pub levels: Vec<pb::Level>,
    /// Waiting for the server (create, resume, rate, branch).
    pub busy: bool,
    /// Set when Evolve is sent, cleared when the next generation's first frame is drawn.
    pub evolving_since: Option<(Instant, u32)>,
    pub last_evolve_latency: Option<Duration>,
    /// The ratings of the Rate in flight, shown as the rated generation's until the
    /// server's state arrives.
    pending_rate: Option<(u32, Vec<u32>, Vec<i32>)>,
    /// retrieve: the result the person pinned as "the one" (generation, candidate); it
    /// takes the best-so-far cell. Kept in the saved-sessions file beside the secret.
    pub pin: Option<(u32, u32)>,
}

/// The best-rated candidate of the session so far, pinned beside the generation.
#[derive(Clone, Debug)]
pub struct Best {
    pub generation_id: u32,
    pub index: u32,
    /// generate / edit: its score; retrieve: 1 for good.
    pub score: u32,
    /// The person pinned it ("the one"), rather than it being the best rated.
    pub pinned: bool,
    /// None until its frames are here (streamed when it is not in memory).
    pub candidate: Option<Candidate>,
    loading: Option<Generation>,
}

pub struct SavedSessions {
    pub file: SavedFile,
    pub path: PathBuf,
    pub states: HashMap<String, pb::SessionState>,
}

#[derive(Clone, Debug)]
pub struct Playback {
    pub playing: bool,
    pub time: f64,
    pub speed: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Panel {
    Hidden,
    Sessions,
    Library,
}

/// How things are shown: playback, camera, trails, which panel, where exports go.
pub struct ViewSettings {
    pub play: Playback,
    pub orbit: Orbit,
    pub trails: bool,
    pub panel: Panel,
    pub export_dir: String,
}

/// What the user is told: errors (typed until drawn), a notice, the first-start hint.
#[derive(Default)]
pub struct Messages {
    pub errors: Vec<ViewerError>,
    pub notice: Option<String>,
    pub hint: bool,
}

/// What the last frame drew, for tests, the benchmark and `--print-session`.
#[derive(Clone, Debug, Default)]
pub struct FrameInfo {
    /// The candidates' views (without their rating strips), in candidate order.
    pub cells: Vec<Rect>,
    /// The pinned best-so-far view, when shown.
    pub best_cell: Option<Rect>,
    pub triangles: u64,
    pub trail_vertices: u32,
    /// The generation whose poses this frame drew, if any had frames.
    pub drawn_generation: Option<u32>,
}

/// How the App runs: the window, or offscreen / under test.
#[derive(Clone, Debug)]
pub struct Options {
    pub server: String,
    pub saved_path: PathBuf,
    /// Real-time playback from the wall clock; offscreen modes step time themselves.
    pub wall_clock: bool,
    /// Save created sessions to the saved-sessions file.
    pub persist: bool,
    pub export_dir: Option<String>,
}

impl Options {
    pub fn window(server: &str) -> Self {
        Self {
            server: server.to_string(),
            saved_path: saved::default_path(),
            wall_clock: true,
            persist: true,
            export_dir: None,
        }
    }
}

pub struct App {
    pub net: Net,
    pub session: SessionView,
    pub best: Option<Best>,
    pub library: LibraryView,
    pub saved: SavedSessions,
    pub view: ViewSettings,
    pub form: NewSession,
    pub messages: Messages,
    pub frame: FrameInfo,
    pub wall_clock: bool,
    pub persist: bool,
    last_tick: Option<Instant>,
    scene: scene::SceneCache,
    /// Set while the first start resumes the newest saved session: if the server no
    /// longer has it (expired, deleted), a new session is started instead.
    start_fallback: bool,
    /// The first start asked for before the server's identity was known (which saved
    /// sessions are this server's depends on it): run when it arrives.
    pending_start: Option<Option<String>>,
}

impl App {
    pub fn new(client: Handle, opts: Options) -> Self {
        let mut messages = Messages::default();
        let file = saved::load(&opts.saved_path).unwrap_or_else(|e| {
            messages
                .errors
                .push(ViewerError::local("Reading the saved sessions", e));
            SavedFile::default()
        });
        let export_dir = opts.export_dir.clone().unwrap_or_else(|| {
            std::env::current_dir()
                .map(|p| p.display().to_string())
                .unwrap_or_else(|_| ".".into())
        });
        let app = Self {
            net: Net {
                client,
                server: opts.server.clone(),
                key: ServerKey::Url(opts.server.clone()),
                identified: false,
                connection: Connection::Connecting,
            },
            session: SessionView::default(),
            best: None,
            library: LibraryView {
                status_supported: true,
                ..Default::default()
            },
            saved: SavedSessions {
                file,
                path: opts.saved_path.clone(),
                states: HashMap::new(),
            },
            view: ViewSettings {
                play: Playback {
                    playing: true,
                    time: 0.0,
                    speed: 1.0,
                },
                orbit: Orbit::default(),
                trails: false,
                panel: Panel::Sessions,
                export_dir,
            },
            form: NewSession::default(),
            messages,
            frame: FrameInfo::default(),
            wall_clock: opts.wall_clock,
            persist: opts.persist,
            last_tick: None,
            scene: scene::SceneCache::default(),
            start_fallback: false,
            pending_start: None,
        };
        app.send(Command::ListMotions);
        // The server's identity (and its library's progress) first: which saved
        // sessions are its own depends on it.
        let legacy = app
            .saved
            .file
            .legacy()
            .map(|s| pb::SessionRef {
                session_id: s.session_id.clone(),
                secret: s.secret.clone(),
                ..Default::default()
            })
            .collect();
        app.send(Command::Identify(legacy));
        app
    }

    /// The window's first start: the session asked for, else the newest saved one of
    /// this server, else a new generate session on the default library with a hint
    /// saying what to do, so a first start lands in a session without a click. Waits
    /// for the server's identity (the grid shows the library's preparation meanwhile).
    pub fn start(&mut self, resume: Option<&str>) {
        if !self.net.identified {
            self.pending_start = Some(resume.map(str::to_string));
            self.session.busy = true;
            return;
        }
        match resume {
            Some(r) => self.resume_saved(r),
            None if self.saved.file.for_server(&self.net.key).next().is_some() => {
                self.start_fallback = true;
                self.resume_saved("last")
            }
            None => {
                self.messages.hint = true;
                self.create_session();
            }
        }
    }

    pub fn send(&self, c: Command) {
        // The network thread only ends with the process.
        let _ = self.net.client.tx.send(c);
    }

    fn error(&mut self, e: ViewerError) {
        self.messages.errors.push(e);
        if self.messages.errors.len() > 4 {
            self.messages.errors.remove(0);
        }
    }

    fn saved_refs(&self) -> Vec<pb::SessionRef> {
        self.saved
            .file
            .for_server(&self.net.key)
            .map(|s| pb::SessionRef {
                session_id: s.session_id.clone(),
                secret: s.secret.clone(),
                ..Default::default()
            })
            .collect()
    }

    pub fn engine(&self) -> Option<EngineKind> {
        self.session
            .state
            .as_ref()
            .map(|s| EngineKind::from_pb(s.engine))
    }

    fn generation_info(&self, id: u32) -> Option<&pb::GenerationInfo> {
        self.session
            .state
            .as_ref()?
            .generations
            .iter()
            .find(|g| g.generation_id == id)
    }

    /// True when the shown generation is the session's current, unrated one.
    pub fn can_rate(&self) -> bool {
        match (&self.session.state, &self.session.generation) {
            (Some(s), Some(g)) => {
                g.generation_id == s.current_generation_id
                    && !self
                        .generation_info(g.generation_id)
                        .is_some_and(|i| i.rated)
                    && !self.session.busy
                    && self.library.preview.is_none()
            }
            _ => false,
        }
    }

    /// True when the session's current generation is on screen, whole, and nothing
    /// is pending: what a test or the benchmark waits for.
    pub fn generation_ready(&self) -> bool {
        !self.session.busy
            && self.session.evolving_since.is_none()
            && self.session.generation.as_ref().is_some_and(|g| g.complete)
            && self
                .session
                .state
                .as_ref()
                .zip(self.session.generation.as_ref())
                .is_some_and(|(s, g)| s.current_generation_id == g.generation_id)
    }

    /// Applies every event the network thread has sent since the last frame.
    pub fn poll(&mut self) {
        while let Ok(e) = self.net.client.rx.try_recv() {
            self.apply(e);
        }
    }

    fn apply(&mut self, e: Event) {
        match e {
            Event::Connection(c) => self.net.connection = c,
            Event::Motions(m) => {
                if self.form.edit_motion.is_empty()
                    && let Some(first) = m.first()
                {
                    self.form.edit_motion = first.id.clone();
                }
                self.library.set_motions(m);
            }
            Event::LibraryStatus(s) => match s {
                Some(s) => self.library.status = Some(s),
                None => self.library.status_supported = false,
            },
            Event::Session {
                state,
                secret,
                created,
            } => {
                if created && self.persist {
                    let server_id = match &self.net.key {
                        ServerKey::Id(id) => Some(id.clone()),
                        ServerKey::Url(_) => None,
                    };
                    self.saved.file.upsert(SavedSession {
                        server: self.net.server.clone(),
                        server_id,
                        pinned: None,
                        session_id: state.session_id.clone(),
                        secret: secret.clone(),
                        engine: EngineKind::from_pb(state.engine).name().into(),
                        created_at: state.created_at,
                    });
                    if let Err(e) = saved::store(&self.saved.path, &self.saved.file) {
                        self.error(ViewerError::local("Saving the session", e));
                    }
                }
                let other_session = self
                    .session
                    .state
                    .as_ref()
                    .is_none_or(|s| s.session_id != state.session_id);
                if other_session {
                    self.best = None;
                    self.session.previous = None;
                    self.session.pin = self
                        .saved
                        .file
                        .sessions
                        .iter()
                        .find(|s| s.session_id == state.session_id)
                        .and_then(|s| s.pinned)
                        .map(|[g, i]| (g, i));
                }
                self.saved
                    .states
                    .insert(state.session_id.clone(), (*state).clone());
                self.start_fallback = false;
                self.session.secret = secret;
                self.session.state = Some(*state);
                self.session.pending_rate = None;
                self.sync_ratings_from_state();
                self.update_best();
            }
            Event::Saved(states) => {
                for s in states {
                    self.saved.states.insert(s.session_id.clone(), s);
                }
            }
            Event::Identity { server_id, known } => self.identified(server_id, known),
            Event::Advanced { rated, next } => {
                let pending = self.session.pending_rate.clone();
                if let Some(s) = &mut self.session.state {
                    for g in &mut s.generations {
                        if g.generation_id == rated {
                            g.rated = true;
                            if let Some((id, scores, levels)) = &pending
                                && *id == rated
                            {
                                g.scores = scores.clone();
                                g.levels = levels.clone();
                            }
                        }
                    }
                    s.current_generation_id = next.generation_id;
                    s.generations
                        .retain(|g| g.generation_id != next.generation_id);
                    s.generations.push(*next);
                }
                self.update_best();
            }
            Event::StreamStart(target, id) => self.stream_start(target, id),
            Event::Chunk(target, c) => self.chunk(target, &c),
            Event::StreamEnd(target, id) => match target {
                Target::Current => {
                    if let Some(g) = &mut self.session.generation
                        && g.generation_id == id
                    {
                        g.complete = true;
                    }
                }
                Target::Best => {
                    if let Some(b) = &mut self.best
                        && b.generation_id == id
                        && let Some(g) = b.loading.take()
                    {
                        b.candidate = g.candidates.get(b.index as usize).cloned().flatten();
                    }
                }
                Target::Preview => {
                    if let Some(p) = &mut self.library.preview
                        && let Some(g) = &mut p.generation
                    {
                        g.complete = true;
                    }
                }
            },
            Event::Exported(p) => self.messages.notice = Some(format!("Exported {}", p.display())),
            Event::Uploaded(info) => {
                self.library.uploading = self.library.uploading.saturating_sub(1);
                self.messages.notice = Some(format!("Uploaded {} as {}", info.name, info.id));
            }
            Event::Removed(id) => {
                self.messages.notice = Some(format!("Removed {id}"));
                if self
                    .library
                    .preview
                    .as_ref()
                    .is_some_and(|p| p.motion_id == id)
                {
                    self.library.preview = None;
                }
            }
            Event::Deleted(id) => {
                self.saved.file.remove(&id);
                self.saved.states.remove(&id);
                if let Err(e) = saved::store(&self.saved.path, &self.saved.file) {
                    self.error(ViewerError::local("Saving the session list", e));
                }
                if self
                    .session
                    .state
                    .as_ref()
                    .is_some_and(|s| s.session_id == id)
                {
                    self.session = SessionView::default();
                    self.best = None;
                }
            }
            Event::Error(op, e) => {
                let gone = matches!(
                    e.code(),
                    Some(
                        tonic::Code::NotFound
                            | tonic::Code::PermissionDenied
                            | tonic::Code::InvalidArgument
                    )
                );
                if self.start_fallback && gone {
                    self.start_fallback = false;
                    self.messages.notice = Some(format!(
                        "The last saved session is gone from the server ({}); started a new one.",
                        e.words()
                    ));
                    self.messages.hint = true;
                    self.create_session();
                    return;
                }
                if op == Op::Upload {
                    self.library.uploading = self.library.uploading.saturating_sub(1);
                } else if op.is_session_change() {
                    self.session.busy = false;
                    self.session.evolving_since = None;
                }
                self.error(e);
                if op == Op::Identify {
                    // No identity to be had (e.g. a missing token): go on by the URL,
                    // so the start says what is wrong in its own words too.
                    self.identified(None, Vec::new());
                }
            }
        }
    }

    /// The server's identity is known: its saved sessions are those it holds, the old
    /// URL-keyed ones it proved it has move to it, and a waiting first start goes on.
    fn identified(&mut self, server_id: Option<String>, known: Vec<pb::SessionState>) {
        self.net.key = match server_id {
            Some(id) => {
                let ids: Vec<String> = known.iter().map(|s| s.session_id.clone()).collect();
                if self.saved.file.adopt(&id, &self.net.server, &ids) > 0
                    && self.persist
                    && let Err(e) = saved::store(&self.saved.path, &self.saved.file)
                {
                    self.error(ViewerError::local("Saving the session list", e));
                }
                ServerKey::Id(id)
            }
            None => ServerKey::Url(self.net.server.clone()),
        };
        for s in known {
            self.saved.states.insert(s.session_id.clone(), s);
        }
        self.net.identified = true;
        let refs = self.saved_refs();
        if !refs.is_empty() {
            self.send(Command::ListSaved(refs));
        }
        if let Some(resume) = self.pending_start.take() {
            self.session.busy = false;
            self.start(resume.as_deref());
        }
    }

    fn stream_start(&mut self, target: Target, id: u32) {
        match target {
            Target::Current => {
                let old = self.session.generation.replace(Generation::new(id));
                if old.as_ref().is_some_and(|g| g.generation_id != id) {
                    self.session.previous = old;
                }
                self.view.play.time = 0.0;
                self.session.scores.clear();
                self.session.levels.clear();
                self.session.busy = false;
            }
            Target::Best => {
                if let Some(b) = &mut self.best
                    && b.generation_id == id
                {
                    b.loading = Some(Generation::new(id));
                }
            }
            Target::Preview => {
                if let Some(p) = &mut self.library.preview {
                    p.generation = Some(Generation::new(id));
                    self.view.play.time = 0.0;
                }
            }
        }
    }

    fn chunk(&mut self, target: Target, c: &pb::MotionChunk) {
        let result = match target {
            Target::Current => match &mut self.session.generation {
                Some(g) => {
                    let r = g.apply(c);
                    let n = g.candidate_count as usize;
                    if self.session.scores.len() != n {
                        self.session.scores.resize(n, 0);
                        self.session.levels.resize(n, pb::Level::Normal);
                        self.sync_ratings_from_state();
                    }
                    r
                }
                None => Ok(()),
            },
            Target::Best => match &mut self.best {
                // Only the best candidate's messages are kept.
                Some(b) if c.candidate_index == b.index => match &mut b.loading {
                    Some(g) => g.apply(c),
                    None => Ok(()),
                },
                _ => Ok(()),
            },
            Target::Preview => match self
                .library
                .preview
                .as_mut()
                .and_then(|p| p.generation.as_mut())
            {
                Some(g) => g.apply(c),
                None => Ok(()),
            },
        };
        if let Err(e) = result {
            self.error(ViewerError::local(
                "Reading the stream",
                format!("the server sent a broken stream: {e}"),
            ));
        }
    }

    /// A rated generation shows the ratings it was given.
    fn sync_ratings_from_state(&mut self) {
        let Some(g) = &self.session.generation else {
            return;
        };
        let Some(info) = self.generation_info(g.generation_id).cloned() else {
            return;
        };
        if !info.rated {
            return;
        }
        for (i, s) in info.scores.iter().enumerate() {
            if let Some(d) = self.session.scores.get_mut(i) {
                *d = *s;
            }
        }
        for (i, l) in info.levels.iter().enumerate() {
            if let Some(d) = self.session.levels.get_mut(i) {
                *d = pb::Level::try_from(*l).unwrap_or(pb::Level::Normal);
            }
        }
    }

    /// Finds the best-rated candidate of the session in its state and pins it; its
    /// frames come from memory when it was on screen, else from a stream.
    fn update_best(&mut self) {
        let Some(state) = &self.session.state else {
            return;
        };
        let pinned = self.session.pin.map(|(g, i)| {
            let good = state
                .generations
                .iter()
                .find(|x| x.generation_id == g)
                .and_then(|x| x.levels.get(i as usize))
                .is_some_and(|l| *l == pb::Level::Good as i32);
            (g, i, u32::from(good))
        });
        let Some((generation_id, index, score)) = pinned.or_else(|| best_rated(state)) else {
            if self.best.as_ref().is_some_and(|b| b.pinned) {
                self.best = None;
            }
            return;
        };
        if let Some(b) = &mut self.best
            && b.generation_id == generation_id
            && b.index == index
        {
            b.pinned = pinned.is_some();
            b.score = score;
            return;
        }
        let in_memory = [&self.session.generation, &self.session.previous]
            .into_iter()
            .flatten()
            .find(|g| g.generation_id == generation_id && g.complete)
            .and_then(|g| g.candidates.get(index as usize).cloned().flatten());
        let fetch = in_memory.is_none();
        self.best = Some(Best {
            generation_id,
            index,
            score,
            pinned: pinned.is_some(),
            candidate: in_memory,
            loading: None,
        });
        if fetch {
            self.send(Command::FetchBest(generation_id));
        }
    }

    /// retrieve: pins candidate `index` of generation `generation_id` as "the one"
    /// (None: unpins, and the best rated takes the cell again). Saved with the session,
    /// so a resume shows it again.
    pub fn pin(&mut self, pin: Option<(u32, u32)>) {
        self.session.pin = pin;
        self.update_best();
        let Some(id) = self.session.state.as_ref().map(|s| s.session_id.clone()) else {
            return;
        };
        if let Some(s) = self
            .saved
            .file
            .sessions
            .iter_mut()
            .find(|s| s.session_id == id)
        {
            s.pinned = pin.map(|(g, i)| [g, i]);
            if self.persist
                && let Err(e) = saved::store(&self.saved.path, &self.saved.file)
            {
                self.error(ViewerError::local("Saving the pinned result", e));
            }
        }
    }

    /// Resumes a session from the saved-sessions file: by id (or its first characters),
    /// or "last" for the newest one of this server.
    pub fn resume_saved(&mut self, which: &str) {
        let found = self
            .saved
            .file
            .for_server(&self.net.key)
            .find(|s| which == "last" || s.session_id.starts_with(which))
            .cloned();
        match found {
            Some(s) => self.resume(s.session_id, s.secret),
            None => {
                let e = ViewerError::local(
                    "Resuming",
                    format!(
                        "no saved session '{which}' for {} in {}.",
                        self.net.server,
                        self.saved.path.display()
                    ),
                );
                self.error(e);
            }
        }
    }

    pub fn resume(&mut self, session_id: String, secret: String) {
        self.session.busy = true;
        self.library.preview = None;
        self.send(Command::Resume { session_id, secret });
    }

    pub fn create_session(&mut self) {
        match self.form.request() {
            Ok(req) => {
                self.session.busy = true;
                self.session.generation = None;
                self.library.preview = None;
                self.send(Command::Create(Box::new(req)));
            }
            Err(e) => self.error(ViewerError::local("Creating the session", e)),
        }
    }

    /// Sends the ratings (unrated cells as the middle of the scale) and breeds the next
    /// generation; nothing when the shown generation cannot be rated.
    pub fn evolve(&mut self) {
        if !self.can_rate() {
            return;
        }
        let Some(g) = &self.session.generation else {
            return;
        };
        let engine = self.engine().unwrap_or(EngineKind::Generate);
        let (lo, hi) = score_range(self.session.state.as_ref());
        let mid = (lo + hi) / 2;
        let n = g.candidate_count as usize;
        let (scores, levels) = if engine == EngineKind::Retrieve {
            let mut l: Vec<i32> = self.session.levels.iter().map(|l| *l as i32).collect();
            l.resize(n, 0);
            (Vec::new(), l)
        } else {
            let mut s: Vec<u32> = self
                .session
                .scores
                .iter()
                .map(|&s| if s == 0 { mid } else { s.clamp(lo, hi) })
                .collect();
            s.resize(n, mid);
            (s, Vec::new())
        };
        let generation_id = g.generation_id;
        self.session.busy = true;
        self.session.evolving_since = Some((Instant::now(), generation_id));
        self.session.pending_rate = Some((generation_id, scores.clone(), levels.clone()));
        self.messages.hint = false;
        self.send(Command::Rate {
            generation_id,
            scores,
            levels,
            request_id: client::request_id(),
        });
    }

    /// Rates cell `cell` (generate / edit), if the shown generation can be rated.
    pub fn set_score(&mut self, cell: usize, score: u32) {
        if self.can_rate() && cell < self.session.scores.len() {
            self.session.scores[cell] = score;
        }
    }

    /// Makes an unrated copy of generation `g` the current one and shows it.
    pub fn branch(&mut self, g: u32) {
        self.session.busy = true;
        self.send(Command::Branch(g));
    }

    pub fn view_generation(&mut self, g: u32) {
        self.library.preview = None;
        self.send(Command::View(Some(g)));
    }

    pub fn export(&mut self, generation_id: u32, candidate: usize) {
        self.send(Command::Export {
            generation_id,
            candidate_index: candidate as u32,
            dir: PathBuf::from(&self.view.export_dir),
        });
    }

    pub fn preview(&mut self, motion: &pb::MotionInfo) {
        self.library.preview = Some(Preview {
            motion_id: motion.id.clone(),
            name: motion.name.clone(),
            generation: None,
        });
        self.send(Command::Preview(motion.id.clone()));
    }

    pub fn upload(&mut self, paths: Vec<PathBuf>) {
        if paths.is_empty() {
            return;
        }
        self.library.uploading += paths.len();
        self.send(Command::Upload(paths));
    }

    /// Opens the system's file dialog on its own thread (it blocks) and uploads what
    /// the user picks.
    pub fn pick_and_upload(&mut self) {
        let tx = self.net.client.tx.clone();
        let spawned = std::thread::Builder::new()
            .name("file-dialog".into())
            .spawn(move || {
                if let Some(paths) = rfd::FileDialog::new()
                    .set_title("Upload BVH files to the library")
                    .add_filter("BVH motion", &["bvh", "BVH"])
                    .pick_files()
                {
                    let _ = tx.send(Command::Upload(paths));
                }
            });
        if let Err(e) = spawned {
            self.error(ViewerError::local("Opening the file dialog", e.to_string()));
        }
    }

    pub fn remove_motion(&mut self, id: &str) {
        self.send(Command::RemoveMotion(id.to_string()));
    }

    /// The loop length: the longest of what is on screen.
    fn duration(&self) -> f64 {
        if let Some(p) = &self.library.preview {
            return p
                .generation
                .as_ref()
                .map(Generation::duration)
                .unwrap_or(0.0);
        }
        let g = self
            .session
            .generation
            .as_ref()
            .map(Generation::duration)
            .unwrap_or(0.0);
        let b = self
            .best
            .as_ref()
            .and_then(|b| b.candidate.as_ref())
            .map(Candidate::duration)
            .unwrap_or(0.0);
        g.max(b)
    }

    pub fn advance_time(&mut self, dt: f64) {
        let dur = self.duration();
        if self.view.play.playing {
            self.view.play.time += dt * self.view.play.speed;
        }
        if dur > 0.0 {
            self.view.play.time = self.view.play.time.rem_euclid(dur);
        }
    }

    /// The whole interface, once a frame.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.poll();
        if self.wall_clock {
            let now = Instant::now();
            let dt = self
                .last_tick
                .map(|t| now.duration_since(t).as_secs_f64())
                .unwrap_or(0.0)
                .min(0.25);
            self.last_tick = Some(now);
            self.advance_time(dt);
        }
        let ctx = ui.ctx().clone();
        self.keys(&ctx);
        self.dropped_files(&ctx);
        egui::Panel::top("top").show(ui, |ui| self.top_bar(ui));
        egui::Panel::bottom("transport").show(ui, |ui| self.transport(ui));
        if self.view.panel != Panel::Hidden {
            egui::Panel::left("side")
                .default_size(280.0)
                .resizable(true)
                .show(ui, |ui| match self.view.panel {
                    // Its list scrolls on its own, drawing only the rows in view.
                    Panel::Library => self.library_panel(ui),
                    _ => {
                        egui::ScrollArea::vertical().show(ui, |ui| self.sessions_panel(ui));
                    }
                });
        }
        egui::CentralPanel::default()
            .frame(
                egui::Frame::central_panel(ui.style())
                    .inner_margin(4.0)
                    .fill(Color32::TRANSPARENT),
            )
            .show(ui, |ui| self.grid(ui));
        if self.view.play.playing
            || self.session.evolving_since.is_some()
            || self.session.busy
            || self.library.uploading > 0
        {
            ctx.request_repaint();
        }
    }

    fn keys(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let (enter, space, t) = ctx.input(|i| {
            (
                i.key_pressed(egui::Key::Enter),
                i.key_pressed(egui::Key::Space),
                i.key_pressed(egui::Key::T),
            )
        });
        if enter {
            self.evolve();
        }
        if space {
            self.view.play.playing = !self.view.play.playing;
        }
        if t {
            self.view.trails = !self.view.trails;
        }
    }

    /// Files dropped on the window are uploaded to the library.
    fn dropped_files(&mut self, ctx: &egui::Context) {
        let paths: Vec<PathBuf> = ctx.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .filter(|p| !p.as_os_str().is_empty())
                .collect()
        });
        if !paths.is_empty() {
            self.view.panel = Panel::Library;
            self.upload(paths);
        }
    }

    /// Called after a frame has been presented (or rendered offscreen and waited for).
    pub fn frame_done(&mut self) {
        if let (Some((since, from)), Some(drawn), Some(s)) = (
            self.session.evolving_since,
            self.frame.drawn_generation,
            &self.session.state,
        ) && drawn != from
            && drawn == s.current_generation_id
            && self.generation_info(drawn).is_some_and(|g| !g.rated)
        {
            self.session.last_evolve_latency = Some(since.elapsed());
            self.session.evolving_since = None;
        }
    }
}

/// The session's score scale (generate / edit), 1..5 when it does not say.
fn score_range(state: Option<&pb::SessionState>) -> (u32, u32) {
    state
        .map(|s| (s.min_score.max(1), s.max_score.max(s.min_score.max(1))))
        .unwrap_or((1, 5))
}

/// The best-rated candidate of a session: the highest score above the middle of the
/// scale (retrieve: a good one), the newest generation on a tie, the first candidate
/// within one. None while nothing stands out.
pub fn best_rated(state: &pb::SessionState) -> Option<(u32, u32, u32)> {
    let retrieve = EngineKind::from_pb(state.engine) == EngineKind::Retrieve;
    let (lo, hi) = score_range(Some(state));
    let mid = (lo + hi) / 2;
    let mut best: Option<(u32, u32, u32)> = None;
    let mut gens: Vec<&pb::GenerationInfo> = state.generations.iter().filter(|g| g.rated).collect();
    gens.sort_by_key(|g| g.generation_id);
    for g in gens {
        let top = if retrieve {
            g.levels
                .iter()
                .position(|l| *l == pb::Level::Good as i32)
                .map(|i| (i as u32, 1))
        } else {
            g.scores
                .iter()
                .copied()
                .enumerate()
                .filter(|(_, s)| *s > mid)
                .fold(None, |acc: Option<(u32, u32)>, (i, s)| match acc {
                    Some((_, b)) if b >= s => acc,
                    _ => Some((i as u32, s)),
                })
        };
        if let Some((i, s)) = top
            && best.is_none_or(|(_, _, b)| s >= b)
        {
            best = Some((g.generation_id, i, s));
        }
    }
    best
}

/// retrieve: how many results the session's rated generations marked good.
pub fn good_so_far(state: &pb::SessionState) -> usize {
    state
        .generations
        .iter()
        .filter(|g| g.rated)
        .flat_map(|g| &g.levels)
        .filter(|l| **l == pb::Level::Good as i32)
        .count()
}

/// Short form of a session id.
fn short(id: &str) -> &str {
    &id[..id.len().min(8)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rated(id: u32, scores: &[u32]) -> pb::GenerationInfo {
        pb::GenerationInfo {
            generation_id: id,
            rated: true,
            scores: scores.to_vec(),
            candidate_count: scores.len() as u32,
            ..Default::default()
        }
    }

    #[test]
    fn best_is_the_highest_score_newest_on_a_tie() {
        let mut st = pb::SessionState {
            engine: pb::Engine::Generate as i32,
            min_score: 1,
            max_score: 5,
            generations: vec![rated(0, &[3, 3, 3])],
            ..Default::default()
        };
        assert_eq!(best_rated(&st), None, "nothing above the middle");
        st.generations = vec![rated(0, &[3, 5, 4]), rated(1, &[4, 3, 3])];
        assert_eq!(best_rated(&st), Some((0, 1, 5)));
        st.generations.push(rated(2, &[2, 5, 5]));
        assert_eq!(best_rated(&st), Some((2, 1, 5)));
        st.generations.push(pb::GenerationInfo {
            generation_id: 3,
            ..Default::default()
        });
        assert_eq!(
            best_rated(&st),
            Some((2, 1, 5)),
            "unrated ones do not count"
        );
    }

    #[test]
    fn evolve_sends_the_ratings_with_a_fresh_request_id() {
        let (tx, mut commands) = tokio::sync::mpsc::unbounded_channel();
        let (_events, rx) = std::sync::mpsc::channel();
        let dir = std::env::temp_dir().join(format!("iec-viewer-evolve-{}", std::process::id()));
        let mut opts = Options::window("http://127.0.0.1:1");
        opts.saved_path = dir.join("sessions.json");
        opts.persist = false;
        let mut app = App::new(Handle { tx, rx }, opts);
        let gen0 = pb::GenerationInfo {
            generation_id: 0,
            candidate_count: 3,
            ..Default::default()
        };
        app.session.state = Some(pb::SessionState {
            engine: pb::Engine::Generate as i32,
            min_score: 1,
            max_score: 5,
            generations: vec![gen0],
            ..Default::default()
        });
        app.session.generation = Some(Generation {
            generation_id: 0,
            candidate_count: 3,
            candidates: vec![None, None, None],
            complete: true,
        });
        app.session.scores = vec![5, 0, 1];
        let mut rates = Vec::new();
        for _ in 0..2 {
            app.evolve();
            app.session.busy = false;
            while let Ok(c) = commands.try_recv() {
                if let Command::Rate {
                    scores, request_id, ..
                } = c
                {
                    rates.push((scores, request_id));
                }
            }
        }
        assert_eq!(rates.len(), 2);
        assert_eq!(rates[0].0, [5, 3, 1], "unrated = the middle of the scale");
        assert_eq!(rates[0].1.len(), 32);
        assert_ne!(rates[0].1, rates[1].1, "each Evolve is a new Rate");
    }

    #[test]
    fn best_in_retrieve_is_the_newest_good_one() {
        let g = |id, levels: Vec<pb::Level>| pb::GenerationInfo {
            generation_id: id,
            rated: true,
            levels: levels.into_iter().map(|l| l as i32).collect(),
            ..Default::default()
        };
        let st = pb::SessionState {
            engine: pb::Engine::Retrieve as i32,
            generations: vec![
                g(0, vec![pb::Level::Normal, pb::Level::Good]),
                g(1, vec![pb::Level::Bad, pb::Level::Normal, pb::Level::Good]),
            ],
            ..Default::default()
        };
        assert_eq!(best_rated(&st), Some((1, 2, 1)));
    }
}
