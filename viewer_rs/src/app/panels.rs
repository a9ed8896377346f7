//! The panels around the grid: the top bar (connection, session, Evolve, messages), the
//! transport (playback, trails), the sessions panel and the library panel.

use eframe::egui::{self, Color32, RichText, Sense, Vec2};

use super::{App, EngineKind, Panel, short};
use crate::client::{Command, Connection};
use crate::pb;

const ERROR_RED: Color32 = Color32::from_rgb(255, 120, 110);
const OK_GREEN: Color32 = Color32::from_rgb(140, 210, 150);

impl App {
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
                Connection::Waiting(_) => (Color32::from_rgb(220, 200, 90), "busy"),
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
                if EngineKind::from_pb(s.engine) == EngineKind::Retrieve {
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
            ui.weak(match self.engine() {
                Some(EngineKind::Retrieve) => {
                    "left click = good, right click = bad, Enter = Evolve"
                }
                Some(_) => "keys 1-5 rate the cell under the mouse, Enter = Evolve",
                None => "",
            });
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

    pub(super) fn library_panel(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            ui.heading("Library");
            if ui
                .small_button("⟳")
                .on_hover_text("List the motions again")
                .clicked()
            {
                self.send(Command::ListMotions);
                self.send(Command::LibraryStatus);
            }
        });
        if let Some(st) = &self.library.status {
            if st.ready {
                ui.weak(format!("ready · {} motions", st.motion_count));
            } else {
                for t in &st.tasks {
                    let frac = if t.total > 0 {
                        t.done as f32 / t.total as f32
                    } else {
                        0.0
                    };
                    let text = if t.message.is_empty() {
                        format!("{}: {}/{}", t.name, t.done, t.total)
                    } else {
                        format!("{}: {}", t.name, t.message)
                    };
                    ui.add(
                        egui::ProgressBar::new(if t.ready { 1.0 } else { frac })
                            .text(text)
                            .animate(!t.ready && t.total == 0),
                    );
                }
            }
        }
        ui.horizontal(|ui| {
            if ui
                .button("Upload BVH…")
                .on_hover_text("Add BVH files to the library (or drop them on the window)")
                .clicked()
            {
                self.pick_and_upload();
            }
            if self.library.uploading > 0 {
                ui.spinner();
                ui.weak(format!("uploading {}", self.library.uploading));
            }
        });
        ui.add(
            egui::TextEdit::singleline(&mut self.library.filter)
                .hint_text("filter by name")
                .desired_width(f32::INFINITY),
        );
        if let Some(p) = &self.library.preview {
            let name = p.name.clone();
            ui.horizontal(|ui| {
                ui.colored_label(
                    Color32::from_rgb(230, 190, 90),
                    format!("previewing {name}"),
                );
                if ui.small_button("back to the session").clicked() {
                    self.library.preview = None;
                }
            });
        }
        ui.separator();
        if self.library.motions().is_empty() {
            ui.weak("no motions yet");
        }
        let mut preview = None;
        let mut remove = None;
        let previewing = self.library.preview.as_ref().map(|p| p.motion_id.clone());
        // Every row is the same height (name, facts, engines: one line each, cut to the
        // panel's width, whole on hover), so only the rows in view are laid out.
        let line = ui.text_style_height(&egui::TextStyle::Body);
        let spacing = ui.spacing().item_spacing.y;
        let row_height = ui.spacing().interact_size.y.max(line) + 2.0 * (line + spacing) + 4.0;
        let (rows, motions) = self.library.rows();
        egui::ScrollArea::vertical()
            .auto_shrink([false, false])
            .show_rows(ui, row_height, rows.len(), |ui, range| {
                for &i in &rows[range] {
                    let m = &motions[i];
                    ui.allocate_ui(egui::vec2(ui.available_width(), row_height), |ui| {
                        ui.set_height(row_height);
                        library_row(ui, m, previewing.as_deref(), &mut preview, &mut remove);
                    });
                }
            });
        if let Some(m) = preview {
            self.preview(&m);
        }
        if let Some(id) = remove {
            self.remove_motion(&id);
        }
    }
}

/// One motion of the library panel: its name (a click previews it), its facts and which
/// engines can use it, one line each.
fn library_row(
    ui: &mut egui::Ui,
    m: &pb::MotionInfo,
    previewing: Option<&str>,
    preview: &mut Option<pb::MotionInfo>,
    remove: &mut Option<String>,
) {
    ui.horizontal(|ui| {
        if ui
            .selectable_label(previewing == Some(m.id.as_str()), &m.name)
            .on_hover_text(motion_details(m))
            .clicked()
        {
            *preview = Some(m.clone());
        }
        if m.uploaded {
            ui.weak("upload");
        }
        if m.owned_by_caller
            && ui
                .small_button("Remove")
                .on_hover_text("Remove this upload from the library")
                .clicked()
        {
            *remove = Some(m.id.clone());
        }
    });
    ui.add(egui::Label::new(RichText::new(motion_facts(m)).weak()).truncate());
    let engines = engine_lines(m);
    ui.add(egui::Label::new(RichText::new(engines.join(" · ")).weak()).truncate())
        .on_hover_text(engines.join("\n"));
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

/// Duration, frame rate, skeleton group and height in one line; facts an older server
/// does not fill show as "?".
pub fn motion_facts(m: &pb::MotionInfo) -> String {
    let group = if m.skeleton_group.is_empty() {
        "?".to_string()
    } else {
        m.skeleton_group.clone()
    };
    let height = if m.standing_height > 0.0 {
        format!("{:.2} m", m.standing_height)
    } else {
        "?".to_string()
    };
    format!(
        "{:.1} s · {:.0} fps · {} joints · group {group} · height {height}",
        m.duration, m.frame_rate, m.num_joints
    )
}

/// The hover text of a motion: its id, where it comes from, and how its units and up
/// axis were decided.
pub fn motion_details(m: &pb::MotionInfo) -> String {
    let mut lines = vec![m.id.clone()];
    if !m.source.is_empty() {
        lines.push(format!("source: {}", m.source));
    }
    if !m.licence.is_empty() {
        lines.push(format!("licence: {}", m.licence));
    }
    if !m.unit.is_empty() || !m.up_axis.is_empty() {
        let how = if m.units_stated { "stated" } else { "guessed" };
        let mut l = format!("unit {} · up {} ({how})", m.unit, m.up_axis);
        if !m.units_reason.is_empty() {
            l.push_str(&format!(": {}", m.units_reason));
        }
        lines.push(l);
    }
    if !m.description.is_empty() {
        lines.push(m.description.clone());
    }
    lines.push("click to preview it in the grid".into());
    lines.join("\n")
}

/// Which engines can use the motion, with the reason for those that cannot.
pub fn engine_lines(m: &pb::MotionInfo) -> Vec<String> {
    if m.engines.is_empty() {
        return vec!["engines: not reported by this server".into()];
    }
    let usable: Vec<&str> = m
        .engines
        .iter()
        .filter(|e| e.usable)
        .map(|e| EngineKind::from_pb(e.engine).name())
        .collect();
    let mut lines = Vec::new();
    if !usable.is_empty() {
        lines.push(format!("usable by {}", usable.join(", ")));
    }
    for e in m.engines.iter().filter(|e| !e.usable) {
        let reason = if e.reason.is_empty() {
            "no reason given"
        } else {
            e.reason.as_str()
        };
        lines.push(format!(
            "not by {}: {reason}",
            EngineKind::from_pb(e.engine).name()
        ));
    }
    lines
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

    #[test]
    fn library_lines_show_facts_and_reasons() {
        let mut m = pb::MotionInfo {
            name: "walk".into(),
            duration: 2.5,
            frame_rate: 120.0,
            num_joints: 38,
            ..Default::default()
        };
        assert!(motion_facts(&m).contains("group ? · height ?"));
        assert_eq!(engine_lines(&m), ["engines: not reported by this server"]);
        m.skeleton_group = "cmu".into();
        m.standing_height = 1.712;
        m.engines = vec![
            pb::EngineSupport {
                engine: pb::Engine::Generate as i32,
                usable: true,
                ..Default::default()
            },
            pb::EngineSupport {
                engine: pb::Engine::Edit as i32,
                usable: true,
                ..Default::default()
            },
            pb::EngineSupport {
                engine: pb::Engine::Retrieve as i32,
                usable: false,
                reason: "shorter than the window".into(),
            },
        ];
        assert_eq!(
            motion_facts(&m),
            "2.5 s · 120 fps · 38 joints · group cmu · height 1.71 m"
        );
        assert_eq!(
            engine_lines(&m),
            [
                "usable by generate, edit",
                "not by retrieve: shorter than the window"
            ]
        );
    }
}
