//! The panels around the grid: the top bar (connection, session, Evolve, messages), the
//! transport (playback, trails), the sessions panel (the library panel is in library.rs).

use eframe::egui::{self, Color32, RichText, Sense, Vec2};

use super::{EngineKind, Panel, RatingScale, State, short};
use crate::client::{Command, Connection};
use crate::pb;

const ERROR_RED: Color32 = Color32::from_rgb(255, 120, 110);
const OK_GREEN: Color32 = Color32::from_rgb(140, 210, 150);

impl State {
    pub(super) fn top_bar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            for (panel, label, hover) in [
                (
                    Panel::Sessions,
                    "☰ Sessions",
                    "Sessions: new, saved, generations",
                ),
                (
                    Panel::Library,
                    "Library",
                    "The server's motions: preview, upload, remove",
                ),
            ] {
                if ui
                    .selectable_label(self.view.panel == panel, label)
                    .on_hover_text(hover)
                    .clicked()
                {
                    self.view.panel = if self.view.panel == panel {
                        Panel::Hidden
                    } else {
                        panel
                    };
                }
            }
            ui.separator();
            let (dot, text) = match &self.net.connection {
                Connection::Connected => (Color32::from_rgb(90, 200, 110), "connected"),
                Connection::Connecting => (Color32::from_rgb(220, 200, 90), "connecting"),
                Connection::Reconnecting(_) => (Color32::from_rgb(230, 110, 80), "reconnecting"),
                Connection::Waiting(_) => (Color32::from_rgb(220, 200, 90), "not ready"),
            };
            let (r, _) = ui.allocate_exact_size(Vec2::splat(12.0), Sense::hover());
            ui.painter().circle_filled(r.center(), 4.5, dot);
            ui.label(format!("{} ({text})", self.net.server));
            ui.separator();
            if let Some(s) = &self.session.state {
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
                if RatingScale::of(Some(s)) == RatingScale::Levels {
                    ui.label(format!("· {} rated good so far", super::good_so_far(s)));
                }
                if let Some(g) = &self.session.generation
                    && g.generation_id != s.current_generation_id
                {
                    ui.colored_label(
                        Color32::from_rgb(230, 190, 90),
                        format!("viewing generation {}", g.generation_id),
                    );
                }
            } else if self.session.busy {
                ui.label("starting a session…");
            } else {
                ui.label("no session: create one or resume one in the sessions panel");
            }
            if let Some(line) = self.library.status.as_ref().and_then(preparation_line) {
                ui.separator();
                ui.weak(line);
            }
            ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                let b = ui
                    .add_enabled(
                        self.can_rate(),
                        egui::Button::new(RichText::new("Evolve (Enter)").strong()),
                    )
                    .on_hover_text("Send the ratings and breed the next generation (Enter)");
                if b.clicked() {
                    self.evolve();
                }
                if self.session.busy || self.session.evolving_since.is_some() {
                    ui.spinner();
                }
                if let Some(l) = self.session.last_evolve_latency {
                    ui.weak(format!("last evolve {:.0} ms", l.as_secs_f64() * 1e3));
                }
            });
        });
        match &self.net.connection {
            Connection::Reconnecting(why) => {
                ui.colored_label(Color32::from_rgb(240, 150, 100), format!("{why} Retrying…"));
            }
            Connection::Waiting(why) => {
                ui.colored_label(Color32::from_rgb(220, 200, 120), format!("{why} Waiting…"));
            }
            _ => {}
        }
        let mut dismiss = None;
        for (i, e) in self.messages.errors.iter().enumerate() {
            ui.horizontal(|ui| {
                ui.colored_label(ERROR_RED, e.words());
                if ui.small_button("×").on_hover_text("Dismiss").clicked() {
                    dismiss = Some(i);
                }
            });
        }
        if let Some(i) = dismiss {
            self.messages.errors.remove(i);
        }
        if let Some(n) = self.messages.notice.clone() {
            ui.horizontal(|ui| {
                ui.colored_label(OK_GREEN, n);
                if ui.small_button("×").on_hover_text("Dismiss").clicked() {
                    self.messages.notice = None;
                }
            });
        }
    }

    pub(super) fn transport(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let play = &mut self.view.play;
            let label = if play.playing {
                "⏸ Pause"
            } else {
                "▶ Play"
            };
            if ui.button(label).on_hover_text("Space").clicked() {
                play.playing = !play.playing;
            }
            let dur = self.duration();
            let play = &mut self.view.play;
            ui.label("time");
            let mut t = play.time;
            let slider = ui.add_sized(
                [ui.available_width() * 0.35, 18.0],
                egui::Slider::new(&mut t, 0.0..=dur.max(0.01))
                    .suffix(" s")
                    .fixed_decimals(2),
            );
            if slider.changed() {
                play.time = t;
            }
            ui.label("speed");
            ui.add(
                egui::Slider::new(&mut play.speed, 0.1..=3.0)
                    .logarithmic(true)
                    .suffix("×")
                    .fixed_decimals(2),
            );
            if ui
                .selectable_label(self.view.trails, "Trails")
                .on_hover_text("Draw each cell's hand, foot and root paths over the loop (T)")
                .clicked()
            {
                self.view.trails = !self.view.trails;
            }
            if self.session.state.is_some() {
                ui.weak(self.scale().hint());
            }
            if let Some(g) = &self.session.generation {
                let (got, total) = g.progress();
                if !g.complete {
                    let frac = if total > 0 {
                        got as f32 / total as f32
                    } else {
                        0.0
                    };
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

    pub(super) fn sessions_panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("New session");
        self.form.ui(ui, self.library.motions());
        if ui
            .add_enabled(!self.session.busy, egui::Button::new("Create session"))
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
        for s in self.saved.file.for_server(&self.net.key) {
            let state = self.saved.states.get(&s.session_id);
            ui.horizontal(|ui| {
                let current = self
                    .session
                    .state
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
            self.resume(session_id, secret);
        }
        if let Some((session_id, secret)) = delete {
            self.send(Command::Delete { session_id, secret });
        }

        ui.separator();
        ui.heading("Generations");
        let mut view = None;
        let mut branch = None;
        if let Some(s) = &self.session.state {
            let shown = self.session.generation.as_ref().map(|g| g.generation_id);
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
                            .small_button(format!("branch {}", g.generation_id))
                            .on_hover_text("Continue from this generation again")
                            .clicked()
                    {
                        branch = Some(g.generation_id);
                    }
                });
            }
        }
        if let Some(g) = view {
            self.view_generation(g);
        }
        if let Some(g) = branch {
            self.branch(g);
        }
        ui.separator();
        ui.label("export folder");
        ui.text_edit_singleline(&mut self.view.export_dir);
    }
}

/// What the library's preparation is doing, for a person waiting on it ("preparing the
/// library: load 8 of 15 · clips"): the first task not ready yet. None once ready.
pub fn preparation_line(st: &pb::LibraryStatus) -> Option<String> {
    if st.ready {
        return None;
    }
    let Some(t) = st.tasks.iter().find(|t| !t.ready) else {
        return Some("preparing the library…".into());
    };
    let mut line = format!("preparing the library: {}", t.name);
    if t.total > 0 {
        line.push_str(&format!(" {} of {}", t.done.min(t.total), t.total));
    }
    if !t.message.is_empty() {
        line.push_str(&format!(" · {}", t.message));
    }
    Some(line)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preparation_line_names_the_task_and_how_far_it_is() {
        let task = |name: &str, done, total, ready, message: &str| pb::PreparationTask {
            name: name.into(),
            done,
            total,
            ready,
            message: message.into(),
        };
        let mut st = pb::LibraryStatus {
            motion_count: 15,
            tasks: vec![
                task("load", 15, 15, true, ""),
                task("transitions", 8, 15, false, "clips"),
            ],
            ready: false,
            ..Default::default()
        };
        assert_eq!(
            preparation_line(&st).as_deref(),
            Some("preparing the library: transitions 8 of 15 · clips")
        );
        st.tasks[1] = task("features", 0, 0, false, "");
        assert_eq!(
            preparation_line(&st).as_deref(),
            Some("preparing the library: features")
        );
        st.ready = true;
        assert_eq!(preparation_line(&st), None);
    }
}
