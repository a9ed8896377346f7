//! The library: the server's motions, the name filter, the preview, and the panel that
//! lists them. At archive scale (10,000 entries) the panel draws only the rows in view
//! (`ScrollArea::show_rows`), and the filter's matches are computed once per change of
//! the filter or the list, never per frame.

use eframe::egui::{self, Color32, RichText};

use super::{EngineKind, State};
use crate::client::Command;
use crate::model::Generation;
use crate::pb;

/// A library motion shown in the grid instead of the generation.
#[derive(Clone, Debug)]
pub struct Preview {
    pub motion_id: String,
    pub name: String,
    pub generation: Option<Generation>,
}

#[derive(Default)]
pub struct LibraryView {
    motions: Vec<pb::MotionInfo>,
    /// Each motion's name and id, lowercased once when the list arrives.
    haystacks: Vec<String>,
    /// The indices of the motions the filter matches, for `matched_for`.
    matched: Vec<usize>,
    matched_for: Option<String>,
    /// The latest preparation progress; None before the first answer.
    pub status: Option<pb::LibraryStatus>,
    /// False once the server said it has no GetLibraryStatus.
    pub status_supported: bool,
    pub preview: Option<Preview>,
    /// Uploads sent and not yet answered.
    pub uploading: usize,
    pub filter: String,
}

impl LibraryView {
    pub fn new() -> Self {
        Self {
            status_supported: true,
            ..Default::default()
        }
    }

    pub fn motions(&self) -> &[pb::MotionInfo] {
        &self.motions
    }

    pub fn set_motions(&mut self, motions: Vec<pb::MotionInfo>) {
        self.haystacks = motions
            .iter()
            .map(|m| format!("{}\n{}", m.name, m.id).to_lowercase())
            .collect();
        self.motions = motions;
        self.matched_for = None;
    }

    /// The rows to list (indices into the motions) and the motions.
    pub fn rows(&mut self) -> (&[usize], &[pb::MotionInfo]) {
        self.matching();
        (&self.matched, &self.motions)
    }

    /// The motions the filter matches (by name or id, any case), in library order.
    pub fn matching(&mut self) -> &[usize] {
        if self.matched_for.as_deref() != Some(self.filter.as_str()) {
            let needle = self.filter.to_lowercase();
            self.matched = (0..self.motions.len())
                .filter(|&i| needle.is_empty() || self.haystacks[i].contains(&needle))
                .collect();
            self.matched_for = Some(self.filter.clone());
        }
        &self.matched
    }
}

impl State {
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
        // The details are written only when hovered, not for every row every frame.
        if ui
            .selectable_label(previewing == Some(m.id.as_str()), &m.name)
            .on_hover_ui(|ui| {
                ui.label(motion_details(m));
            })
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
        .on_hover_ui(|ui| {
            ui.label(engines.join("\n"));
        });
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

    fn motion(id: &str, name: &str) -> pb::MotionInfo {
        pb::MotionInfo {
            id: id.into(),
            name: name.into(),
            ..Default::default()
        }
    }

    #[test]
    fn the_filter_matches_names_and_ids_and_follows_changes() {
        let mut lib = LibraryView::default();
        lib.set_motions(vec![
            motion("cmu/02_01", "Walk"),
            motion("fair/run", "jog"),
            motion("upload/x", "walk back"),
        ]);
        assert_eq!(lib.matching(), [0, 1, 2]);
        lib.filter = "WALK".into();
        assert_eq!(lib.matching(), [0, 2]);
        lib.filter = "fair".into();
        assert_eq!(lib.matching(), [1]);
        lib.set_motions(vec![motion("fair/a", "a"), motion("cmu/b", "b")]);
        assert_eq!(lib.matching(), [0], "a new list is filtered again");
    }

    /// At archive scale the panel lays out only the rows in view (a row's name is in the
    /// accessibility tree only when it was laid out), and the filter typed into its field
    /// narrows the list to exactly the motions whose name or id contains it (kittest: no
    /// server, no GPU). Its speed is the benchmark's (`benchmarks/viewer.py`).
    #[test]
    fn at_archive_scale_only_the_rows_in_view_are_laid_out_and_the_filter_narrows() {
        use egui_kittest::Harness;
        use egui_kittest::kittest::{NodeT, Queryable};

        let dir = std::env::temp_dir().join(format!("iec-viewer-archive-{}", std::process::id()));
        let mut opts = super::super::Options::window("http://127.0.0.1:1");
        opts.saved_path = dir.join("sessions.json");
        opts.persist = false;
        let mut state = State::new(opts);
        let n = 10_000;
        let names: Vec<String> = (0..n).map(|i| format!("take {i}")).collect();
        state.library.set_motions(
            (0..n)
                .map(|i| motion(&format!("archive/{i:05}"), &names[i]))
                .collect(),
        );
        let mut h = Harness::builder()
            .with_size(egui::vec2(320.0, 800.0))
            .build_ui_state(|ui, s: &mut State| s.library_panel(ui), state);
        h.run();
        let shown = |h: &Harness<State>| -> Vec<String> {
            h.query_all_by_label_contains("take ")
                .filter_map(|node| node.accesskit_node().label())
                .collect()
        };
        // The rows at the top, in library order, and only those the panel's height holds.
        let top = shown(&h);
        assert!(
            (5..40).contains(&top.len()),
            "{} rows laid out of {n}",
            top.len()
        );
        assert_eq!(top, names[..top.len()]);

        // Typed into the filter field: the matches (computed here by hand) in library
        // order, again only as many as are in view.
        h.get_by_role(egui::accesskit::Role::TextInput).click();
        h.run();
        h.get_by_role(egui::accesskit::Role::TextInput)
            .type_text("TAKE 12");
        h.run();
        let want: Vec<&String> = names.iter().filter(|m| m.contains("take 12")).collect();
        assert_eq!(h.state_mut().library.matching().len(), want.len());
        let rows = shown(&h);
        assert!(
            (5..40).contains(&rows.len()),
            "{} rows laid out",
            rows.len()
        );
        assert_eq!(rows.iter().collect::<Vec<_>>(), want[..rows.len()]);

        // Narrower: one motion; by its id, any case; none.
        for (filter, want) in [
            ("take 1234", vec!["take 1234"]),
            ("ARCHIVE/09999", vec!["take 9999"]),
            ("no such motion", vec![]),
        ] {
            h.state_mut().library.filter = filter.into();
            h.run();
            assert_eq!(shown(&h), want, "filtered by {filter:?}");
        }
        let _ = std::fs::remove_dir_all(dir);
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
