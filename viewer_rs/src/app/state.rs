//! The viewer's state, grouped by concern (`net`, `session`, `best`, `library`, `saved`,
//! `view`, `messages`), and what it answers about itself. What events do to it is in
//! `events.rs` (`State::apply(Event) -> Vec<Command>`), what the person's actions do in
//! `actions.rs`; neither needs a server or a window, so `tests.rs` checks them alone.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use eframe::egui::Rect;

use super::form::{EngineKind, NewSession};
use super::library::LibraryView;
use super::rating::RatingScale;
use super::scene;
use crate::client::{Command, Connection};
use crate::error::ViewerError;
use crate::model::{Candidate, Generation};
use crate::pb;
use crate::render::Orbit;
use crate::saved::{self, SavedFile, ServerKey};

/// The server and what the network side says about the connection.
pub struct Net {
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
    pub(super) pending_rate: Option<(u32, Vec<u32>, Vec<i32>)>,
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
    pub(super) loading: Option<Generation>,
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

/// Everything the viewer knows and shows. It never touches the network or the window:
/// events come in through `apply`, actions are methods, and both queue the commands
/// for the network thread (`take_commands`), which `App` sends.
pub struct State {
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
    pub(super) scene: scene::SceneCache,
    /// Commands for the network thread, queued until `take_commands`.
    outbox: Vec<Command>,
    /// Set when the person asked for the file dialog (the window opens it).
    pub(super) pick_files: bool,
    /// Set while the first start resumes the newest saved session: if the server no
    /// longer has it (expired, deleted), a new session is started instead.
    pub(super) start_fallback: bool,
    /// The first start asked for before the server's identity was known (which saved
    /// sessions are this server's depends on it): run when it arrives.
    pub(super) pending_start: Option<Option<String>>,
}

impl State {
    /// The state of a viewer just started, with its first commands queued: the
    /// library's motions and the server's identity.
    pub fn new(opts: Options) -> Self {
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
        let mut app = Self {
            net: Net {
                server: opts.server.clone(),
                key: ServerKey::Url(opts.server.clone()),
                identified: false,
                connection: Connection::Connecting,
            },
            session: SessionView::default(),
            best: None,
            library: LibraryView::new(),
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
            scene: scene::SceneCache::default(),
            outbox: Vec::new(),
            pick_files: false,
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

    /// Queues a command for the network thread.
    pub fn send(&mut self, c: Command) {
        self.outbox.push(c);
    }

    /// The commands queued since the last call, in order.
    pub fn take_commands(&mut self) -> Vec<Command> {
        std::mem::take(&mut self.outbox)
    }

    pub(super) fn error(&mut self, e: ViewerError) {
        self.messages.errors.push(e);
        if self.messages.errors.len() > 4 {
            self.messages.errors.remove(0);
        }
    }

    pub(super) fn saved_refs(&self) -> Vec<pb::SessionRef> {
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

    pub(super) fn generation_info(&self, id: u32) -> Option<&pb::GenerationInfo> {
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

    /// How the session's candidates are rated (1..5 when there is no session yet).
    pub fn scale(&self) -> RatingScale {
        RatingScale::of(self.session.state.as_ref())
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
