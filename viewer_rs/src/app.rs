//! The viewer's state and interface. The same `ui` runs in the real window (eframe) and
//! offscreen (screenshots, benchmarks, scripted input), so what the tests see is what a
//! person sees.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use eframe::egui::{self, Color32, Key, Pos2, Rect, RichText, Sense, Stroke, Vec2};
use eframe::egui_wgpu;

use crate::client::{Command, Connection, Event, Handle};
use crate::model::Generation;
use crate::pb;
use crate::render::{CellDraw, CellUniform, Instance, Orbit, Scene, SkeletonCallback};
use crate::saved::{self, SavedFile, SavedSession};

pub const BONE_COLOR: [f32; 3] = [0.93, 0.55, 0.17];
const JOINT_COLOR: [f32; 3] = [0.97, 0.92, 0.82];
/// The window's clear colour is the unrated cells' background, so those cost no fill
/// at all (software rasterisers are fill-bound); panels and gaps paint over it.
pub const CELL_BG: Color32 = Color32::from_rgb(34, 37, 44);
const GOOD_BG: Color32 = Color32::from_rgb(28, 74, 44);
const BAD_BG: Color32 = Color32::from_rgb(86, 30, 32);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EngineKind {
    Generate,
    Edit,
    Retrieve,
}

impl EngineKind {
    pub fn from_pb(e: i32) -> Self {
        match pb::Engine::try_from(e) {
            Ok(pb::Engine::Edit) => Self::Edit,
            Ok(pb::Engine::Retrieve) => Self::Retrieve,
            _ => Self::Generate,
        }
    }
    pub fn to_pb(self) -> pb::Engine {
        match self {
            Self::Generate => pb::Engine::Generate,
            Self::Edit => pb::Engine::Edit,
            Self::Retrieve => pb::Engine::Retrieve,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Generate => "generate",
            Self::Edit => "edit",
            Self::Retrieve => "retrieve",
        }
    }
}

/// The "new session" form; zero / empty fields mean the preset's value.
#[derive(Clone, Debug)]
pub struct NewSession {
    pub engine: EngineKind,
    pub preset: String,
    pub population: u32,
    pub seed: String,
    pub gene_length: u32,
    pub blend_frames: u32,
    pub metric: String,
    pub blend: String,
    pub edit_motion: String,
    pub weight_min: f64,
    pub weight_max: f64,
    pub representation: String,
    pub crossover: String,
    pub results: u32,
    pub normalisation: String,
    pub window_seconds: f64,
}

impl Default for NewSession {
    fn default() -> Self {
        Self {
            engine: EngineKind::Generate,
            preset: "default".into(),
            population: 8,
            seed: String::new(),
            gene_length: 0,
            blend_frames: 0,
            metric: String::new(),
            blend: String::new(),
            edit_motion: String::new(),
            weight_min: 0.0,
            weight_max: 2.0,
            representation: String::new(),
            crossover: String::new(),
            results: 8,
            normalisation: String::new(),
            window_seconds: 0.0,
        }
    }
}

impl NewSession {
    pub fn request(&self) -> Result<pb::CreateSessionRequest, String> {
        let seed = match self.seed.trim() {
            "" => None,
            s => Some(s.parse::<u64>().map_err(|_| {
                format!("The seed '{s}' is not a whole number (leave it empty for a random one).")
            })?),
        };
        let options = match self.engine {
            EngineKind::Generate => {
                pb::create_session_request::Options::Generate(pb::GenerateOptions {
                    gene_length: self.gene_length,
                    blend_frames: self.blend_frames,
                    metric: self.metric.clone(),
                    blend: self.blend.clone(),
                    ..Default::default()
                })
            }
            EngineKind::Edit => {
                if self.edit_motion.is_empty() {
                    return Err("Pick the motion to edit first.".into());
                }
                if self.weight_min > self.weight_max {
                    return Err("The lowest weight must not exceed the highest.".into());
                }
                pb::create_session_request::Options::Edit(pb::EditOptions {
                    motion_id: self.edit_motion.clone(),
                    weight_min: Some(self.weight_min),
                    weight_max: Some(self.weight_max),
                    representation: self.representation.clone(),
                    crossover: self.crossover.clone(),
                    ..Default::default()
                })
            }
            EngineKind::Retrieve => {
                pb::create_session_request::Options::Retrieve(pb::RetrieveOptions {
                    results: self.results,
                    normalisation: self.normalisation.clone(),
                    window_seconds: self.window_seconds,
                    ..Default::default()
                })
            }
        };
        Ok(pb::CreateSessionRequest {
            engine: self.engine.to_pb() as i32,
            ga: Some(pb::GaOptions {
                preset: self.preset.clone(),
                population: if self.engine == EngineKind::Retrieve {
                    0
                } else {
                    self.population
                },
                ..Default::default()
            }),
            options: Some(options),
            seed,
            ..Default::default()
        })
    }
}

#[derive(Clone, Debug)]
pub struct Playback {
    pub playing: bool,
    pub time: f64,
    pub speed: f64,
}

/// What the scripted input (tests) and the benchmark need to know of the last frame.
#[derive(Clone, Debug, Default)]
pub struct FrameInfo {
    pub cells: Vec<Rect>,
    pub triangles: u64,
    /// The generation whose poses this frame drew, if any had frames.
    pub drawn_generation: Option<u32>,
}

pub struct App {
    pub client: Handle,
    pub server: String,
    pub connection: Connection,
    pub motions: Vec<pb::MotionInfo>,
    pub session: Option<pb::SessionState>,
    pub secret: String,
    pub generation: Option<Generation>,
    /// generate / edit: 0 = not rated yet (sent as the middle of the scale).
    pub scores: Vec<u32>,
    pub levels: Vec<pb::Level>,
    pub play: Playback,
    pub orbit: Orbit,
    pub form: NewSession,
    pub saved: SavedFile,
    pub saved_path: PathBuf,
    pub saved_states: HashMap<String, pb::SessionState>,
    pub export_dir: String,
    pub side_panel: bool,
    pub errors: Vec<String>,
    pub notice: Option<String>,
    /// Set when Evolve is sent, cleared when the next generation's first frame is drawn.
    pub evolving_since: Option<(Instant, u32)>,
    pub last_evolve_latency: Option<Duration>,
    pub busy: bool,
    pub frame: FrameInfo,
    /// Real-time playback uses the wall clock; offscreen modes step time themselves.
    pub wall_clock: bool,
    /// Save created sessions to the saved-sessions file (not for offscreen runs).
    pub persist: bool,
    last_tick: Option<Instant>,
    pose: Vec<[f32; 3]>,
}

impl App {
    pub fn new(client: Handle, server: String) -> Self {
        let saved_path = saved::default_path();
        let mut errors = Vec::new();
        let saved = saved::load(&saved_path).unwrap_or_else(|e| {
            errors.push(e);
            SavedFile::default()
        });
        let export_dir = std::env::current_dir()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|_| ".".into());
        let app = Self {
            client,
            server,
            connection: Connection::Connecting,
            motions: Vec::new(),
            session: None,
            secret: String::new(),
            generation: None,
            scores: Vec::new(),
            levels: Vec::new(),
            play: Playback {
                playing: true,
                time: 0.0,
                speed: 1.0,
            },
            orbit: Orbit::default(),
            form: NewSession::default(),
            saved,
            saved_path,
            saved_states: HashMap::new(),
            export_dir,
            side_panel: true,
            errors,
            notice: None,
            evolving_since: None,
            last_evolve_latency: None,
            busy: false,
            frame: FrameInfo::default(),
            wall_clock: true,
            persist: true,
            last_tick: None,
            pose: Vec::new(),
        };
        app.send(Command::ListMotions);
        let refs = app.saved_refs();
        if !refs.is_empty() {
            app.send(Command::ListSaved(refs));
        }
        app
    }

    pub fn send(&self, c: Command) {
        // The network thread only ends with the process.
        let _ = self.client.tx.send(c);
    }

    fn saved_refs(&self) -> Vec<pb::SessionRef> {
        self.saved
            .for_server(&self.server)
            .map(|s| pb::SessionRef {
                session_id: s.session_id.clone(),
                secret: s.secret.clone(),
                ..Default::default()
            })
            .collect()
    }

    pub fn engine(&self) -> Option<EngineKind> {
        self.session.as_ref().map(|s| EngineKind::from_pb(s.engine))
    }

    fn generation_info(&self, id: u32) -> Option<&pb::GenerationInfo> {
        self.session
            .as_ref()?
            .generations
            .iter()
            .find(|g| g.generation_id == id)
    }

    /// True when the shown generation is the session's current, unrated one.
    pub fn can_rate(&self) -> bool {
        match (&self.session, &self.generation) {
            (Some(s), Some(g)) => {
                g.generation_id == s.current_generation_id
                    && !self
                        .generation_info(g.generation_id)
                        .is_some_and(|i| i.rated)
                    && !self.busy
            }
            _ => false,
        }
    }

    /// Applies every event the network thread has sent since the last frame.
    pub fn poll(&mut self) {
        while let Ok(e) = self.client.rx.try_recv() {
            self.apply(e);
        }
    }

    fn apply(&mut self, e: Event) {
        match e {
            Event::Connection(c) => self.connection = c,
            Event::Motions(m) => {
                if self.form.edit_motion.is_empty()
                    && let Some(first) = m.first()
                {
                    self.form.edit_motion = first.id.clone();
                }
                self.motions = m;
            }
            Event::Session {
                state,
                secret,
                created,
            } => {
                if created && self.persist {
                    self.saved.upsert(SavedSession {
                        server: self.server.clone(),
                        session_id: state.session_id.clone(),
                        secret: secret.clone(),
                        engine: EngineKind::from_pb(state.engine).name().into(),
                        created_at: state.created_at,
                    });
                    if let Err(e) = saved::store(&self.saved_path, &self.saved) {
                        self.errors.push(e);
                    }
                }
                self.saved_states
                    .insert(state.session_id.clone(), (*state).clone());
                self.secret = secret;
                self.session = Some(*state);
                self.sync_ratings_from_state();
            }
            Event::Saved(states) => {
                for s in states {
                    self.saved_states.insert(s.session_id.clone(), s);
                }
            }
            Event::Advanced { rated, next } => {
                if let Some(s) = &mut self.session {
                    for g in &mut s.generations {
                        if g.generation_id == rated {
                            g.rated = true;
                        }
                    }
                    s.current_generation_id = next.generation_id;
                    s.generations
                        .retain(|g| g.generation_id != next.generation_id);
                    s.generations.push(*next);
                }
            }
            Event::StreamStart(id) => {
                self.generation = Some(Generation::new(id));
                self.play.time = 0.0;
                self.scores.clear();
                self.levels.clear();
                self.busy = false;
            }
            Event::Chunk(c) => {
                if let Some(g) = &mut self.generation {
                    if let Err(e) = g.apply(&c) {
                        self.errors
                            .push(format!("The server sent a broken stream: {e}"));
                    }
                    let n = g.candidate_count as usize;
                    if self.scores.len() != n {
                        self.scores.resize(n, 0);
                        self.levels.resize(n, pb::Level::Normal);
                        self.sync_ratings_from_state();
                    }
                }
            }
            Event::StreamEnd(id) => {
                if let Some(g) = &mut self.generation
                    && g.generation_id == id
                {
                    g.complete = true;
                }
            }
            Event::Exported(p) => self.notice = Some(format!("Exported {}", p.display())),
            Event::Deleted(id) => {
                self.saved.remove(&self.server, &id);
                self.saved_states.remove(&id);
                if let Err(e) = saved::store(&self.saved_path, &self.saved) {
                    self.errors.push(e);
                }
                if self.session.as_ref().is_some_and(|s| s.session_id == id) {
                    self.session = None;
                    self.generation = None;
                }
            }
            Event::Error(msg) => {
                self.busy = false;
                self.evolving_since = None;
                self.errors.push(msg);
                if self.errors.len() > 4 {
                    self.errors.remove(0);
                }
            }
        }
    }

    /// A rated generation shows the ratings it was given.
    fn sync_ratings_from_state(&mut self) {
        let Some(g) = &self.generation else { return };
        let Some(info) = self.generation_info(g.generation_id).cloned() else {
            return;
        };
        if !info.rated {
            return;
        }
        for (i, s) in info.scores.iter().enumerate() {
            if let Some(d) = self.scores.get_mut(i) {
                *d = *s;
            }
        }
        for (i, l) in info.levels.iter().enumerate() {
            if let Some(d) = self.levels.get_mut(i) {
                *d = pb::Level::try_from(*l).unwrap_or(pb::Level::Normal);
            }
        }
    }

    /// Resumes a session from the saved-sessions file: by id (or its first characters),
    /// or "last" for the newest one of this server.
    pub fn resume_saved(&mut self, which: &str) {
        let found = self
            .saved
            .for_server(&self.server)
            .find(|s| which == "last" || s.session_id.starts_with(which))
            .cloned();
        match found {
            Some(s) => {
                self.busy = true;
                self.send(Command::Resume {
                    session_id: s.session_id,
                    secret: s.secret,
                });
            }
            None => self.errors.push(format!(
                "No saved session '{which}' for {} in {}.",
                self.server,
                self.saved_path.display()
            )),
        }
    }

    pub fn create_session(&mut self) {
        match self.form.request() {
            Ok(req) => {
                self.busy = true;
                self.generation = None;
                self.send(Command::Create(Box::new(req)));
            }
            Err(e) => self.errors.push(e),
        }
    }

    pub fn evolve(&mut self) {
        if !self.can_rate() {
            return;
        }
        let Some(g) = &self.generation else { return };
        let engine = self.engine().unwrap_or(EngineKind::Generate);
        let (lo, hi) = self
            .session
            .as_ref()
            .map(|s| (s.min_score.max(1), s.max_score.max(s.min_score.max(1))))
            .unwrap_or((1, 5));
        let mid = (lo + hi) / 2;
        let n = g.candidate_count as usize;
        let (scores, levels) = if engine == EngineKind::Retrieve {
            let mut l: Vec<i32> = self.levels.iter().map(|l| *l as i32).collect();
            l.resize(n, 0);
            (Vec::new(), l)
        } else {
            let mut s: Vec<u32> = self
                .scores
                .iter()
                .map(|&s| if s == 0 { mid } else { s.clamp(lo, hi) })
                .collect();
            s.resize(n, mid);
            (s, Vec::new())
        };
        self.busy = true;
        self.evolving_since = Some((Instant::now(), g.generation_id));
        self.send(Command::Rate {
            generation_id: g.generation_id,
            scores,
            levels,
        });
    }

    /// Makes an unrated copy of generation `g` the current one and shows it.
    pub fn branch(&mut self, g: u32) {
        self.busy = true;
        self.send(Command::Branch(g));
    }

    pub fn export(&mut self, candidate: usize) {
        if let Some(g) = &self.generation {
            self.send(Command::Export {
                generation_id: g.generation_id,
                candidate_index: candidate as u32,
                dir: PathBuf::from(&self.export_dir),
            });
        }
    }

    fn advance_time(&mut self, dt: f64) {
        let dur = self
            .generation
            .as_ref()
            .map(Generation::duration)
            .unwrap_or(0.0);
        if self.play.playing {
            self.play.time += dt * self.play.speed;
        }
        if dur > 0.0 {
            self.play.time = self.play.time.rem_euclid(dur);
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
        egui::Panel::top("top").show(ui, |ui| self.top_bar(ui));
        egui::Panel::bottom("transport").show(ui, |ui| self.transport(ui));
        if self.side_panel {
            egui::Panel::left("side")
                .default_size(250.0)
                .resizable(true)
                .show(ui, |ui| {
                    egui::ScrollArea::vertical().show(ui, |ui| self.side(ui));
                });
        }
        egui::CentralPanel::default()
            .frame(
                egui::Frame::central_panel(ui.style())
                    .inner_margin(4.0)
                    .fill(Color32::TRANSPARENT),
            )
            .show(ui, |ui| self.grid(ui));
        if self.play.playing || self.evolving_since.is_some() || self.busy {
            ctx.request_repaint();
        }
    }

    fn keys(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let (enter, space) = ctx.input(|i| (i.key_pressed(Key::Enter), i.key_pressed(Key::Space)));
        if enter {
            self.evolve();
        }
        if space {
            self.play.playing = !self.play.playing;
        }
    }

    fn top_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            if ui
                .selectable_label(self.side_panel, "☰ Sessions")
                .on_hover_text("Show or hide the session panel")
                .clicked()
            {
                self.side_panel = !self.side_panel;
            }
            ui.separator();
            let (dot, text) = match &self.connection {
                Connection::Connected => (Color32::from_rgb(90, 200, 110), "connected".to_string()),
                Connection::Connecting => {
                    (Color32::from_rgb(220, 200, 90), "connecting".to_string())
                }
                Connection::Reconnecting(_) => {
                    (Color32::from_rgb(230, 110, 80), "reconnecting".to_string())
                }
            };
            let (r, _) = ui.allocate_exact_size(Vec2::splat(12.0), Sense::hover());
            ui.painter().circle_filled(r.center(), 4.5, dot);
            ui.label(format!("{} ({text})", self.server));
            ui.separator();
            if let Some(s) = &self.session {
                let engine = EngineKind::from_pb(s.engine).name();
                let depth = s
                    .generations
                    .iter()
                    .find(|g| g.generation_id == s.current_generation_id)
                    .map(|g| g.depth)
                    .unwrap_or(0);
                ui.label(format!(
                    "{engine} session {} · generation {} (depth {depth}) · seed {}",
                    short(&s.session_id),
                    s.current_generation_id,
                    s.seed
                ));
                if let Some(g) = &self.generation
                    && g.generation_id != s.current_generation_id
                {
                    ui.colored_label(
                        Color32::from_rgb(230, 190, 90),
                        format!("viewing generation {}", g.generation_id),
                    );
                }
            } else {
                ui.label("no session: create one or resume one in the session panel");
            }
            ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                let enabled = self.can_rate();
                let b = ui
                    .add_enabled(
                        enabled,
                        egui::Button::new(RichText::new("Evolve (Enter)").strong()),
                    )
                    .on_hover_text("Send the ratings and breed the next generation (Enter)");
                if b.clicked() {
                    self.evolve();
                }
                if self.busy || self.evolving_since.is_some() {
                    ui.spinner();
                }
                if let Some(l) = self.last_evolve_latency {
                    ui.weak(format!("last evolve {:.0} ms", l.as_secs_f64() * 1e3));
                }
            });
        });
        if let Connection::Reconnecting(why) = &self.connection {
            ui.colored_label(Color32::from_rgb(240, 150, 100), format!("{why} Retrying…"));
        }
        let mut dismiss = None;
        for (i, e) in self.errors.iter().enumerate() {
            ui.horizontal(|ui| {
                ui.colored_label(Color32::from_rgb(255, 120, 110), e);
                if ui.small_button("✕").clicked() {
                    dismiss = Some(i);
                }
            });
        }
        if let Some(i) = dismiss {
            self.errors.remove(i);
        }
        if let Some(n) = self.notice.clone() {
            ui.horizontal(|ui| {
                ui.colored_label(Color32::from_rgb(140, 210, 150), n);
                if ui.small_button("✕").clicked() {
                    self.notice = None;
                }
            });
        }
    }

    fn transport(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let label = if self.play.playing {
                "⏸ Pause"
            } else {
                "▶ Play"
            };
            if ui.button(label).on_hover_text("Space").clicked() {
                self.play.playing = !self.play.playing;
            }
            let dur = self
                .generation
                .as_ref()
                .map(Generation::duration)
                .unwrap_or(0.0);
            ui.label("time");
            let mut t = self.play.time;
            let slider = ui.add_sized(
                [ui.available_width() * 0.45, 18.0],
                egui::Slider::new(&mut t, 0.0..=dur.max(0.01))
                    .suffix(" s")
                    .fixed_decimals(2),
            );
            if slider.changed() {
                self.play.time = t;
            }
            ui.label("speed");
            ui.add(
                egui::Slider::new(&mut self.play.speed, 0.1..=3.0)
                    .logarithmic(true)
                    .suffix("×")
                    .fixed_decimals(2),
            );
            ui.weak(match self.engine() {
                Some(EngineKind::Retrieve) => {
                    "left click = good, right click = bad, Enter = Evolve"
                }
                Some(_) => "keys 1-5 rate the cell under the mouse, Enter = Evolve",
                None => "",
            });
            if let Some(g) = &self.generation {
                let (got, total) = g.progress();
                let frac = if total > 0 {
                    got as f32 / total as f32
                } else {
                    0.0
                };
                if !g.complete {
                    ui.add(
                        egui::ProgressBar::new(frac)
                            .desired_width(140.0)
                            .text(format!("streaming {got}/{total} frames")),
                    );
                } else {
                    ui.weak(format!("{} candidates · {total} frames", g.candidate_count));
                }
            }
        });
    }

    fn side(&mut self, ui: &mut egui::Ui) {
        ui.heading("New session");
        let f = &mut self.form;
        egui::ComboBox::from_label("engine")
            .selected_text(f.engine.name())
            .show_ui(ui, |ui| {
                for e in [EngineKind::Generate, EngineKind::Edit, EngineKind::Retrieve] {
                    ui.selectable_value(&mut f.engine, e, e.name());
                }
            });
        combo(ui, "preset", &mut f.preset, &["default", "paper"]);
        ui.horizontal(|ui| {
            ui.label("seed");
            ui.add(
                egui::TextEdit::singleline(&mut f.seed)
                    .hint_text("random")
                    .desired_width(90.0),
            );
        });
        match f.engine {
            EngineKind::Generate => {
                drag(ui, "population", &mut f.population);
                drag(ui, "gene length (0 = preset)", &mut f.gene_length);
                drag(ui, "blend frames (0 = preset)", &mut f.blend_frames);
                combo(ui, "metric", &mut f.metric, &["", "point_cloud", "paper"]);
                combo(ui, "blend", &mut f.blend, &["", "slerp", "euler_lerp"]);
            }
            EngineKind::Edit => {
                drag(ui, "population", &mut f.population);
                let name = self
                    .motions
                    .iter()
                    .find(|m| m.id == f.edit_motion)
                    .map(|m| m.name.clone())
                    .unwrap_or_else(|| f.edit_motion.clone());
                egui::ComboBox::from_label("motion")
                    .selected_text(name)
                    .width(150.0)
                    .show_ui(ui, |ui| {
                        for m in &self.motions {
                            ui.selectable_value(
                                &mut f.edit_motion,
                                m.id.clone(),
                                format!("{} ({:.1} s)", m.name, m.duration),
                            );
                        }
                    });
                ui.horizontal(|ui| {
                    ui.label("weights");
                    ui.add(
                        egui::DragValue::new(&mut f.weight_min)
                            .speed(0.05)
                            .range(-4.0..=4.0),
                    );
                    ui.label("to");
                    ui.add(
                        egui::DragValue::new(&mut f.weight_max)
                            .speed(0.05)
                            .range(-4.0..=8.0),
                    );
                });
                combo(
                    ui,
                    "representation",
                    &mut f.representation,
                    &["", "rotvec", "unwrapped_euler", "euler"],
                );
                combo(
                    ui,
                    "crossover",
                    &mut f.crossover,
                    &["", "blend", "one_point"],
                );
            }
            EngineKind::Retrieve => {
                drag(ui, "results per generation", &mut f.results);
                combo(
                    ui,
                    "normalisation",
                    &mut f.normalisation,
                    &["", "zscore", "raw"],
                );
                ui.horizontal(|ui| {
                    ui.label("window seconds");
                    ui.add(
                        egui::DragValue::new(&mut f.window_seconds)
                            .speed(0.1)
                            .range(0.0..=30.0),
                    );
                });
            }
        }
        if ui
            .add_enabled(!self.busy, egui::Button::new("Create session"))
            .clicked()
        {
            self.create_session();
        }

        ui.separator();
        ui.horizontal(|ui| {
            ui.heading("Saved sessions");
            if ui
                .small_button("⟳")
                .on_hover_text("Refresh from the server")
                .clicked()
            {
                let refs = self.saved_refs();
                self.send(Command::ListSaved(refs));
            }
        });
        let mut resume = None;
        let mut delete = None;
        for s in self.saved.for_server(&self.server) {
            let state = self.saved_states.get(&s.session_id);
            ui.horizontal(|ui| {
                let current = self
                    .session
                    .as_ref()
                    .is_some_and(|c| c.session_id == s.session_id);
                let text = match state {
                    Some(st) => format!(
                        "{} {} · gen {}",
                        s.engine,
                        short(&s.session_id),
                        st.current_generation_id
                    ),
                    None => format!("{} {}", s.engine, short(&s.session_id)),
                };
                ui.label(if current {
                    RichText::new(text).strong()
                } else {
                    RichText::new(text)
                });
                if ui.small_button("resume").clicked() {
                    resume = Some((s.session_id.clone(), s.secret.clone()));
                }
                if ui
                    .small_button("🗑")
                    .on_hover_text("Delete on the server")
                    .clicked()
                {
                    delete = Some((s.session_id.clone(), s.secret.clone()));
                }
            });
        }
        if let Some((session_id, secret)) = resume {
            self.busy = true;
            self.send(Command::Resume { session_id, secret });
        }
        if let Some((session_id, secret)) = delete {
            self.send(Command::Delete { session_id, secret });
        }

        ui.separator();
        ui.heading("Generations");
        let mut view = None;
        let mut branch = None;
        if let Some(s) = &self.session {
            let shown = self.generation.as_ref().map(|g| g.generation_id);
            for g in s.generations.iter().rev() {
                ui.horizontal(|ui| {
                    let mut text = format!("{} · depth {}", g.generation_id, g.depth);
                    if let Some(p) = g.parent_id {
                        text.push_str(&format!(" · from {p}"));
                    }
                    text.push_str(if g.rated { " · rated" } else { " · to rate" });
                    if ui
                        .selectable_label(shown == Some(g.generation_id), text)
                        .clicked()
                    {
                        view = Some(g.generation_id);
                    }
                    if g.rated
                        && ui
                            .small_button("branch")
                            .on_hover_text("Continue from this generation again")
                            .clicked()
                    {
                        branch = Some(g.generation_id);
                    }
                });
            }
        }
        if let Some(g) = view {
            self.send(Command::View(Some(g)));
        }
        if let Some(g) = branch {
            self.branch(g);
        }
        ui.separator();
        ui.label("export folder");
        ui.text_edit_singleline(&mut self.export_dir);
    }

    fn grid(&mut self, ui: &mut egui::Ui) {
        let area = ui.available_rect_before_wrap();
        let resp = ui.allocate_rect(area, Sense::click_and_drag());
        let Some(g) = &self.generation else {
            let text = if self.busy {
                "waiting for the server…"
            } else {
                "Create a session (or resume one) to see candidates here."
            };
            ui.painter().text(
                area.center(),
                egui::Align2::CENTER_CENTER,
                text,
                egui::FontId::proportional(18.0),
                Color32::GRAY,
            );
            self.frame = FrameInfo::default();
            return;
        };
        let n = (g.candidate_count as usize)
            .max(g.candidates.len())
            .min(crate::render::MAX_CELLS);
        let cells = layout_cells(area, n);
        let engine = self.engine().unwrap_or(EngineKind::Generate);
        let can_rate = self.can_rate();
        let hover = resp.hover_pos().or_else(|| ui.ctx().pointer_hover_pos());
        let hovered = hover.and_then(|p| cells.iter().position(|c| c.contains(p)));
        let footer = 24.0;
        let header = 16.0;
        let views: Vec<Rect> = cells
            .iter()
            .map(|c| {
                Rect::from_min_max(
                    c.min + Vec2::new(0.0, header),
                    c.max - Vec2::new(0.0, footer),
                )
            })
            .collect();

        // Camera: drag to orbit, middle/secondary drag or shift-drag to pan, scroll to zoom.
        if resp.dragged_by(egui::PointerButton::Primary) && !ui.input(|i| i.modifiers.shift) {
            let d = resp.drag_delta();
            self.orbit.yaw -= d.x * 0.01;
            self.orbit.pitch = (self.orbit.pitch + d.y * 0.01).clamp(-0.2, 1.45);
        } else if resp.dragged() {
            let d = resp.drag_delta();
            let h = views.first().map(|v| v.height()).unwrap_or(300.0).max(50.0);
            self.orbit.pan[0] -= d.x / h;
            self.orbit.pan[1] += d.y / h;
        }
        if resp.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.orbit.zoom = (self.orbit.zoom * (scroll * 0.002).exp()).clamp(0.2, 6.0);
            }
            if resp.double_clicked() {
                self.orbit = Orbit::default();
            }
        }

        // Rating by keys 1..5 on the hovered cell; retrieve by left / right click.
        if can_rate && let Some(h) = hovered {
            if engine == EngineKind::Retrieve {
                let clicked_view = resp
                    .interact_pointer_pos()
                    .is_some_and(|p| views[h].contains(p));
                if clicked_view && resp.clicked() {
                    self.levels[h] = if self.levels[h] == pb::Level::Good {
                        pb::Level::Normal
                    } else {
                        pb::Level::Good
                    };
                } else if clicked_view && resp.secondary_clicked() {
                    self.levels[h] = if self.levels[h] == pb::Level::Bad {
                        pb::Level::Normal
                    } else {
                        pb::Level::Bad
                    };
                }
            } else if !ui.ctx().egui_wants_keyboard_input() {
                let keys = [Key::Num1, Key::Num2, Key::Num3, Key::Num4, Key::Num5];
                for (k, key) in keys.iter().enumerate() {
                    if ui.input(|i| i.key_pressed(*key)) && h < self.scores.len() {
                        self.scores[h] = k as u32 + 1;
                    }
                }
            }
        }

        // Backgrounds first, then the one 3D callback, then text on top.
        let painter = ui.painter_at(area);
        paint_gaps(&painter, area, &cells, ui.visuals().panel_fill);
        for (i, c) in cells.iter().enumerate() {
            // The view itself is painted by the floor pass; only the strips need egui.
            let bg = self.cell_color(engine, i);
            let top = Rect::from_min_max(c.min, Pos2::new(c.max.x, views[i].min.y));
            let bottom = Rect::from_min_max(Pos2::new(c.min.x, views[i].max.y), c.max);
            painter.rect_filled(
                top,
                egui::CornerRadius {
                    nw: 4,
                    ne: 4,
                    sw: 0,
                    se: 0,
                },
                bg,
            );
            painter.rect_filled(
                bottom,
                egui::CornerRadius {
                    nw: 0,
                    ne: 0,
                    sw: 4,
                    se: 4,
                },
                bg,
            );
            if Some(i) == hovered {
                painter.rect_stroke(
                    *c,
                    4.0,
                    Stroke::new(1.5, Color32::from_gray(170)),
                    egui::StrokeKind::Inside,
                );
            }
        }
        let scene = self.build_scene(&views);
        self.frame = FrameInfo {
            cells: views.clone(),
            triangles: scene.triangles(),
            drawn_generation: self
                .generation
                .as_ref()
                .filter(|g| g.has_frames())
                .map(|g| g.generation_id),
        };
        painter.add(egui_wgpu::Callback::new_paint_callback(
            area,
            SkeletonCallback { scene },
        ));

        let g = self.generation.as_ref().expect("checked above");
        let mut export = None;
        for (i, c) in cells.iter().enumerate() {
            let cand = g.candidates.get(i).and_then(|c| c.as_ref());
            let label = match cand {
                Some(c) if c.frames_received < c.num_frames => {
                    format!("{}  ({}/{})", c.label, c.frames_received, c.num_frames)
                }
                Some(c) if c.label.is_empty() => c.motion_id.clone(),
                Some(c) => c.label.clone(),
                None => "waiting…".into(),
            };
            let mut job = egui::text::LayoutJob::simple_singleline(
                format!("{} {label}", i + 1),
                egui::FontId::proportional(12.0),
                Color32::from_gray(200),
            );
            job.wrap = egui::text::TextWrapping::truncate_at_width(c.width() - 10.0);
            let galley = painter.layout_job(job);
            painter.galley(c.min + Vec2::new(6.0, 2.0), galley, Color32::from_gray(200));
            let foot = Rect::from_min_max(
                Pos2::new(c.min.x + 4.0, c.max.y - footer + 2.0),
                c.max - Vec2::new(4.0, 2.0),
            );
            let mut child = ui.new_child(
                egui::UiBuilder::new()
                    .max_rect(foot)
                    .layout(egui::Layout::left_to_right(egui::Align::Center)),
            );
            if engine == EngineKind::Retrieve {
                let (t, col) = match self.levels.get(i).copied().unwrap_or(pb::Level::Normal) {
                    pb::Level::Good => ("good", Color32::from_rgb(120, 220, 140)),
                    pb::Level::Bad => ("bad", Color32::from_rgb(240, 120, 110)),
                    pb::Level::Normal => ("normal", Color32::from_gray(150)),
                };
                child.colored_label(col, t);
            } else {
                for s in 1..=5u32 {
                    let sel = self.scores.get(i) == Some(&s);
                    let b = child.add_enabled(
                        can_rate || sel,
                        egui::Button::selectable(sel, format!(" {s} ")),
                    );
                    if b.clicked() && can_rate && i < self.scores.len() {
                        self.scores[i] = s;
                    }
                }
            }
            child.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                if ui
                    .small_button("BVH")
                    .on_hover_text("Export this candidate to the export folder")
                    .clicked()
                {
                    export = Some(i);
                }
            });
        }
        if let Some(i) = export {
            self.export(i);
        }
    }

    fn cell_color(&self, engine: EngineKind, i: usize) -> Color32 {
        if engine == EngineKind::Retrieve {
            return match self.levels.get(i).copied().unwrap_or(pb::Level::Normal) {
                pb::Level::Good => GOOD_BG,
                pb::Level::Bad => BAD_BG,
                pb::Level::Normal => CELL_BG,
            };
        }
        match self.scores.get(i).copied().unwrap_or(0) {
            1 => Color32::from_rgb(78, 34, 36),
            2 => Color32::from_rgb(60, 38, 40),
            4 => Color32::from_rgb(36, 58, 44),
            5 => GOOD_BG,
            _ => CELL_BG,
        }
    }

    /// Instances for every cell at the current playback time.
    fn build_scene(&mut self, views: &[Rect]) -> Scene {
        let mut scene = Scene::default();
        let Some(g) = &self.generation else {
            return scene;
        };
        let t = self.play.time;
        let engine = self.engine().unwrap_or(EngineKind::Generate);
        for (i, view) in views.iter().enumerate() {
            let bones_start = scene.instances.len() as u32;
            let cand = g.candidates.get(i).and_then(|c| c.as_ref());
            let mut focus = [0.0, 0.0, 0.0];
            let mut height = 1.7;
            let mut floor_y = 0.0;
            let mut joints_start = bones_start;
            if let Some(c) = cand
                && c.pose_at(t, &mut self.pose)
            {
                height = c.height;
                floor_y = if c.floor_y.is_finite() {
                    c.floor_y
                } else {
                    0.0
                };
                // Follow the root across the floor, and up when the whole body leaves
                // the floor (a jump), so the figure stays in its cell.
                let lowest = self.pose.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
                let lift = (lowest - floor_y).max(0.0);
                if let Some(r) = c.root_at(t) {
                    focus = [r[0], lift, r[2]];
                }
                let r = height * 0.02;
                let cell = [i as u32, 0, 0, 0];
                for (j, &p) in c.parents.iter().enumerate() {
                    if p < 0 {
                        continue;
                    }
                    let (a, b) = (self.pose[p as usize], self.pose[j]);
                    let end = c.is_end_site[j];
                    scene.instances.push(Instance {
                        a: [a[0], a[1], a[2], r],
                        b: [b[0], b[1], b[2], if end { r * 0.55 } else { r * 0.8 }],
                        color: [BONE_COLOR[0], BONE_COLOR[1], BONE_COLOR[2], 1.0],
                        meta: cell,
                    });
                }
                joints_start = scene.instances.len() as u32;
                for (j, p) in self.pose.iter().enumerate() {
                    let rad = if c.is_end_site[j] { r * 0.9 } else { r * 1.45 };
                    scene.instances.push(Instance {
                        a: [p[0], p[1], p[2], rad],
                        b: [p[0], p[1], p[2], rad],
                        color: [JOINT_COLOR[0], JOINT_COLOR[1], JOINT_COLOR[2], 1.0],
                        meta: [i as u32, 1, 0, 0],
                    });
                }
            }
            let end = scene.instances.len() as u32;
            let aspect = view.width() / view.height().max(1.0);
            let (view_proj, eye) = self.orbit.cell_camera(focus, height, floor_y, aspect);
            scene.cells.push(CellDraw {
                rect: *view,
                uniform: CellUniform {
                    view_proj,
                    inv_view_proj: crate::render::invert(&view_proj).unwrap_or_default(),
                    eye: [eye[0], eye[1], eye[2], 1.0],
                    floor: [focus[0], floor_y, focus[2], height * 2.5],
                    bg: {
                        let col = self.cell_color(engine, i);
                        let c = col.to_normalized_gamma_f32();
                        // w = 1: paint the background (the clear colour is not it).
                        [c[0], c[1], c[2], if col == CELL_BG { 0.0 } else { 1.0 }]
                    },
                },
                bones: bones_start..joints_start,
                joints: joints_start..end,
            });
        }
        scene
    }

    /// Called after a frame has been presented (or rendered offscreen and waited for).
    pub fn frame_done(&mut self) {
        if let (Some((since, from)), Some(drawn), Some(s)) = (
            self.evolving_since,
            self.frame.drawn_generation,
            &self.session,
        ) && drawn != from
            && drawn == s.current_generation_id
            && self.generation_info(drawn).is_some_and(|g| !g.rated)
        {
            self.last_evolve_latency = Some(since.elapsed());
            self.evolving_since = None;
        }
    }
}

/// Columns x rows that make the cells as large as possible (8 in a wide window: 4 x 2).
pub fn grid_shape(n: usize, w: f32, h: f32) -> (usize, usize) {
    let mut best = (1, n.max(1), 0.0f32);
    for cols in 1..=n.max(1) {
        let rows = n.max(1).div_ceil(cols);
        let cw = w / cols as f32;
        let ch = h / rows as f32;
        // A cell is mostly a standing figure plus its rating strip: favour ~0.9 aspect.
        let size = cw.min(ch * 1.1);
        if size > best.2 + 0.5 {
            best = (cols, rows, size);
        }
    }
    (best.0, best.1)
}

pub fn layout_cells(area: Rect, n: usize) -> Vec<Rect> {
    let (cols, rows) = grid_shape(n, area.width(), area.height());
    let gap = 4.0;
    let cw = (area.width() - gap * (cols as f32 - 1.0)) / cols as f32;
    let ch = (area.height() - gap * (rows as f32 - 1.0)) / rows as f32;
    (0..n)
        .map(|i| {
            let (c, r) = (i % cols, i / cols);
            Rect::from_min_size(
                Pos2::new(
                    area.min.x + c as f32 * (cw + gap),
                    area.min.y + r as f32 * (ch + gap),
                ),
                Vec2::new(cw, ch),
            )
        })
        .collect()
}

/// Fills the parts of `area` no cell covers (the clear colour shows through the rest).
fn paint_gaps(painter: &egui::Painter, area: Rect, cells: &[Rect], fill: Color32) {
    let mut xs: Vec<f32> = vec![area.min.x, area.max.x];
    let mut ys: Vec<f32> = vec![area.min.y, area.max.y];
    for c in cells {
        xs.extend([c.min.x, c.max.x]);
        ys.extend([c.min.y, c.max.y]);
    }
    xs.sort_by(f32::total_cmp);
    xs.dedup();
    ys.sort_by(f32::total_cmp);
    ys.dedup();
    for wx in xs.windows(2) {
        for wy in ys.windows(2) {
            let r = Rect::from_min_max(Pos2::new(wx[0], wy[0]), Pos2::new(wx[1], wy[1]));
            if r.width() > 0.0 && r.height() > 0.0 && !cells.iter().any(|c| c.contains(r.center()))
            {
                painter.rect_filled(r, 0.0, fill);
            }
        }
    }
}

fn short(id: &str) -> &str {
    &id[..id.len().min(8)]
}

fn combo(ui: &mut egui::Ui, label: &str, value: &mut String, options: &[&str]) {
    let shown = |v: &str| {
        if v.is_empty() {
            "(preset)".to_string()
        } else {
            v.to_string()
        }
    };
    egui::ComboBox::from_label(label)
        .selected_text(shown(value))
        .show_ui(ui, |ui| {
            for o in options {
                ui.selectable_value(value, o.to_string(), shown(o));
            }
        });
}

fn drag(ui: &mut egui::Ui, label: &str, v: &mut u32) {
    ui.horizontal(|ui| {
        ui.add(egui::DragValue::new(v).range(0..=64));
        ui.label(label);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eight_candidates_make_four_by_two_in_a_wide_window() {
        assert_eq!(grid_shape(8, 1270.0, 600.0), (4, 2));
        let cells = layout_cells(Rect::from_min_size(Pos2::ZERO, Vec2::new(1270.0, 600.0)), 8);
        assert_eq!(cells.len(), 8);
        for (i, a) in cells.iter().enumerate() {
            for b in &cells[i + 1..] {
                assert!(!a.intersects(b.shrink(0.5)), "{a:?} overlaps {b:?}");
            }
        }
    }

    #[test]
    fn form_checks_its_fields() {
        let mut f = NewSession {
            seed: "x".into(),
            ..Default::default()
        };
        assert!(f.request().unwrap_err().contains("seed"));
        f.seed = "12".into();
        let r = f.request().unwrap();
        assert_eq!(r.seed, Some(12));
        f.engine = EngineKind::Edit;
        assert!(f.request().unwrap_err().contains("motion"));
    }
}
