//! The viewer's state and interface. The same `ui` runs in the real window (eframe),
//! offscreen (screenshots, benchmarks) and in the UI tests (egui_kittest), so what the
//! tests see is what a person sees.
//!
//! - `state.rs`: `State`, all the viewer knows, grouped by concern; no network, no window;
//! - `events.rs`: what the network's events do to it (`State::apply(Event) -> Vec<Command>`);
//! - `actions.rs`: what the person's actions do to it (each queues its commands);
//! - `rating.rs`: the rating scale (scores or levels) and the best rated so far;
//! - `library.rs`: the library list, its filter, the preview and the library panel;
//! - `form.rs`: the new-session form;
//! - `panels.rs`: top bar, transport, the sessions panel;
//! - `grid.rs`: the cells, their layout and input (rating, camera);
//! - `scene.rs`: the GPU instances of each cell (skeletons, trails);
//! - here: `App`, the state wired to the network thread, and the frame's layout.
//!
//! `tests.rs` checks the state's behaviour without a server; `viewer_rs/tests/ui.rs`
//! drives the whole `App` against a real one.

mod actions;
mod events;
mod form;
mod grid;
mod library;
mod panels;
mod rating;
mod scene;
mod state;
#[cfg(test)]
mod tests;

use std::ops::{Deref, DerefMut};
use std::path::PathBuf;
use std::time::Instant;

use eframe::egui::{self, Color32};

use crate::client::{Command, Handle};
use crate::error::ViewerError;

pub use form::{EngineKind, NewSession};
pub use grid::{grid_shape, layout_cells};
pub use library::{LibraryView, Preview, engine_lines, motion_details, motion_facts};
pub use panels::preparation_line;
pub use rating::{RatingScale, best_rated, good_so_far};
pub use scene::TRAIL_COLORS;
pub use state::{
    Best, FrameInfo, Messages, Net, Options, Panel, Playback, SavedSessions, SessionView, State,
    ViewSettings,
};

pub const BONE_COLOR: [f32; 3] = [0.93, 0.55, 0.17];
/// The window's clear colour is the unrated cells' background, so those cost no fill
/// at all (software rasterisers are fill-bound); the gaps between cells paint over it,
/// and the bars and the side panel show it (`bare_panel`).
pub const CELL_BG: Color32 = Color32::from_rgb(34, 37, 44);

/// The state wired to the network thread: events in, commands out, once a frame (and
/// whenever `poll` is called). Reads and writes of the state go through it (`Deref`).
pub struct App {
    pub state: State,
    client: Handle,
    last_tick: Option<Instant>,
}

impl Deref for App {
    type Target = State;
    fn deref(&self) -> &State {
        &self.state
    }
}

impl DerefMut for App {
    fn deref_mut(&mut self) -> &mut State {
        &mut self.state
    }
}

impl App {
    pub fn new(client: Handle, opts: Options) -> Self {
        let mut app = Self {
            state: State::new(opts),
            client,
            last_tick: None,
        };
        app.flush();
        app
    }

    /// Sends the queued commands, then applies every event the network thread has sent
    /// since the last call (and sends what they call for).
    pub fn poll(&mut self) {
        self.flush();
        while let Ok(e) = self.client.rx.try_recv() {
            for c in self.state.apply(e) {
                self.send_now(c);
            }
        }
    }

    fn send_now(&self, c: Command) {
        // The network thread only ends with the process.
        let _ = self.client.tx.send(c);
    }

    fn flush(&mut self) {
        for c in self.state.take_commands() {
            self.send_now(c);
        }
        if std::mem::take(&mut self.state.pick_files) {
            self.open_file_dialog();
        }
    }

    /// Opens the system's file dialog on its own thread (it blocks) and uploads what
    /// the person picks.
    fn open_file_dialog(&mut self) {
        let tx = self.client.tx.clone();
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
            self.state
                .error(ViewerError::local("Opening the file dialog", e.to_string()));
        }
    }

    /// The whole interface, once a frame.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.poll();
        if self.state.wall_clock {
            let now = Instant::now();
            let dt = self
                .last_tick
                .map(|t| now.duration_since(t).as_secs_f64())
                .unwrap_or(0.0)
                .min(0.25);
            self.last_tick = Some(now);
            self.state.advance_time(dt);
        }
        self.state.frame_ui(ui);
        self.flush();
    }
}

impl State {
    /// The frame's layout: bars, the side panel, the grid.
    fn frame_ui(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        self.keys(&ctx);
        self.dropped_files(&ctx);
        egui::Panel::top("top")
            .frame(bare_panel(ui.style()))
            .show(ui, |ui| self.top_bar(ui));
        egui::Panel::bottom("transport")
            .frame(bare_panel(ui.style()))
            .show(ui, |ui| self.transport(ui));
        if self.view.panel != Panel::Hidden {
            egui::Panel::left("side")
                .frame(bare_panel(ui.style()))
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
}

/// A bar's or side panel's frame with no fill of its own: the pass's clear colour
/// (`CELL_BG`) is its background. On lavapipe a filled side panel with text over it cost
/// ~10-14 ms of CPU a frame (the library panel, 15 or 10,000 entries alike, and the
/// sessions panel), the same text over the clear colour or the fill alone next to
/// nothing; the filled top and bottom bars ~7 ms (docs/viewer.md, "Library panel at
/// archive scale").
fn bare_panel(style: &egui::Style) -> egui::Frame {
    egui::Frame::side_top_panel(style).fill(Color32::TRANSPARENT)
}

/// Short form of a session id.
fn short(id: &str) -> &str {
    &id[..id.len().min(8)]
}
