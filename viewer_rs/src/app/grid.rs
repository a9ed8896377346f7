//! The grid: one cell per candidate (plus the pinned best so far), or the library
//! preview; their layout, input (rating keys and clicks, the orbit camera) and the
//! strips of text and buttons around each view.

use eframe::egui::{self, Color32, Key, Pos2, Rect, Sense, Stroke, Vec2};
use eframe::egui_wgpu;

use super::scene::{self, CellContent};
use super::{CELL_BG, FrameInfo, RatingScale, State};
use crate::model::Candidate;
use crate::pb;
use crate::render::{MAX_CELLS, Orbit, SkeletonCallback};

const GOOD_BG: Color32 = Color32::from_rgb(28, 74, 44);
const BAD_BG: Color32 = Color32::from_rgb(86, 30, 32);
const BEST_BG: Color32 = Color32::from_rgb(52, 46, 26);
const FOOTER: f32 = 24.0;
const HEADER: f32 = 16.0;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Candidate(usize),
    Best,
    Preview,
}

impl State {
    pub(super) fn grid(&mut self, ui: &mut egui::Ui) {
        let area = ui.available_rect_before_wrap();
        let resp = ui.allocate_rect(area, Sense::click_and_drag());
        let kinds: Vec<Kind> = if self.library.preview.is_some() {
            vec![Kind::Preview]
        } else if let Some(g) = &self.session.generation {
            let n = (g.candidate_count as usize)
                .max(g.candidates.len())
                .min(MAX_CELLS - 1);
            let mut k: Vec<Kind> = (0..n).map(Kind::Candidate).collect();
            if self.best.is_some() {
                k.push(Kind::Best);
            }
            k
        } else {
            Vec::new()
        };
        if kinds.is_empty() {
            let preparing = self
                .library
                .status
                .as_ref()
                .and_then(super::preparation_line);
            let text = match preparing {
                Some(line) if self.session.busy => {
                    format!("{line}\nthe session starts when it is ready")
                }
                _ if self.session.busy => "waiting for the server…".to_string(),
                _ => "Create a session (or resume one) to see candidates here.".to_string(),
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
        }
        let cells = layout_cells(area, kinds.len());
        let views: Vec<Rect> = cells
            .iter()
            .map(|c| {
                Rect::from_min_max(
                    c.min + Vec2::new(0.0, HEADER),
                    c.max - Vec2::new(0.0, FOOTER),
                )
            })
            .collect();
        let scale = self.scale();
        let hover = resp.hover_pos().or_else(|| ui.ctx().pointer_hover_pos());
        let hovered = hover.and_then(|p| cells.iter().position(|c| c.contains(p)));
        self.camera_input(ui, &resp, &views);
        self.rating_input(ui, &resp, &kinds, &views, hovered, scale);

        // Backgrounds first, then the one 3D callback, then text on top.
        let painter = ui.painter_at(area);
        paint_gaps(&painter, area, &cells, ui.visuals().panel_fill);
        let colors: Vec<Color32> = kinds.iter().map(|k| self.cell_color(scale, *k)).collect();
        for (i, c) in cells.iter().enumerate() {
            // The view itself is painted by the floor pass; only the strips need egui.
            let top = Rect::from_min_max(c.min, Pos2::new(c.max.x, views[i].min.y));
            let bottom = Rect::from_min_max(Pos2::new(c.min.x, views[i].max.y), c.max);
            let round = |n, s| egui::CornerRadius {
                nw: n,
                ne: n,
                sw: s,
                se: s,
            };
            painter.rect_filled(top, round(4, 0), colors[i]);
            painter.rect_filled(bottom, round(0, 4), colors[i]);
            if Some(i) == hovered {
                painter.rect_stroke(
                    *c,
                    4.0,
                    Stroke::new(1.5, Color32::from_gray(170)),
                    egui::StrokeKind::Inside,
                );
            }
            if kinds[i] == Kind::Best {
                painter.rect_stroke(
                    *c,
                    4.0,
                    Stroke::new(1.5, Color32::from_rgb(220, 180, 80)),
                    egui::StrokeKind::Inside,
                );
            }
        }
        // The cache is taken out while the cells borrow the candidates.
        let mut cache = std::mem::take(&mut self.scene);
        let contents: Vec<CellContent> = kinds
            .iter()
            .zip(&views)
            .zip(&colors)
            .map(|((k, v), bg)| CellContent {
                view: *v,
                candidate: self.candidate(*k),
                bg: *bg,
                key: self.cell_key(*k),
            })
            .collect();
        let scene = scene::build(
            &mut cache,
            &contents,
            self.view.play.time,
            &self.view.orbit,
            self.view.trails,
        );
        drop(contents);
        self.scene = cache;
        let trail_vertices = scene::trail_vertices(&scene);
        self.frame = FrameInfo {
            cells: kinds
                .iter()
                .zip(&views)
                .filter(|(k, _)| matches!(k, Kind::Candidate(_)))
                .map(|(_, v)| *v)
                .collect(),
            best_cell: kinds
                .iter()
                .position(|k| *k == Kind::Best)
                .map(|i| views[i]),
            triangles: scene.triangles(),
            trail_vertices,
            drawn_generation: self
                .session
                .generation
                .as_ref()
                .filter(|g| g.has_frames() && self.library.preview.is_none())
                .map(|g| g.generation_id),
        };
        painter.add(egui_wgpu::Callback::new_paint_callback(
            area,
            SkeletonCallback { scene },
        ));
        for (i, c) in cells.iter().enumerate() {
            self.cell_strips(ui, &painter, *c, kinds[i], scale);
        }
        self.overlays(ui, area);
    }

    fn candidate(&self, k: Kind) -> Option<&Candidate> {
        match k {
            Kind::Candidate(i) => self
                .session
                .generation
                .as_ref()
                .and_then(|g| g.candidates.get(i))
                .and_then(Option::as_ref),
            Kind::Best => self.best.as_ref().and_then(|b| b.candidate.as_ref()),
            Kind::Preview => self
                .library
                .preview
                .as_ref()
                .and_then(|p| p.generation.as_ref())
                .and_then(|g| g.candidates.first())
                .and_then(Option::as_ref),
        }
    }

    fn cell_key(&self, k: Kind) -> String {
        match k {
            Kind::Candidate(i) => format!(
                "g{}:{i}",
                self.session
                    .generation
                    .as_ref()
                    .map(|g| g.generation_id)
                    .unwrap_or(0)
            ),
            Kind::Best => self
                .best
                .as_ref()
                .map(|b| format!("b{}:{}", b.generation_id, b.index))
                .unwrap_or_default(),
            Kind::Preview => self
                .library
                .preview
                .as_ref()
                .map(|p| format!("p{}", p.motion_id))
                .unwrap_or_default(),
        }
    }

    /// Drag to orbit, middle/secondary drag or shift-drag to pan, scroll to zoom.
    fn camera_input(&mut self, ui: &egui::Ui, resp: &egui::Response, views: &[Rect]) {
        let orbit = &mut self.view.orbit;
        if resp.dragged_by(egui::PointerButton::Primary) && !ui.input(|i| i.modifiers.shift) {
            let d = resp.drag_delta();
            orbit.yaw -= d.x * 0.01;
            orbit.pitch = (orbit.pitch + d.y * 0.01).clamp(-0.2, 1.45);
        } else if resp.dragged() {
            let d = resp.drag_delta();
            let h = views.first().map(|v| v.height()).unwrap_or(300.0).max(50.0);
            orbit.pan[0] -= d.x / h;
            orbit.pan[1] += d.y / h;
        }
        if resp.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                orbit.zoom = (orbit.zoom * (scroll * 0.002).exp()).clamp(0.2, 6.0);
            }
            if resp.double_clicked() {
                *orbit = Orbit::default();
            }
        }
    }

    /// Keys 1..5 on the hovered cell; retrieve: left click = good, right click = bad,
    /// the same click again = back to normal.
    fn rating_input(
        &mut self,
        ui: &egui::Ui,
        resp: &egui::Response,
        kinds: &[Kind],
        views: &[Rect],
        hovered: Option<usize>,
        scale: RatingScale,
    ) {
        if !self.can_rate() {
            return;
        }
        let Some((h, Kind::Candidate(c))) = hovered.map(|h| (h, kinds[h])) else {
            return;
        };
        if scale == RatingScale::Levels {
            let in_view = resp
                .interact_pointer_pos()
                .is_some_and(|p| views[h].contains(p));
            let levels = &mut self.session.levels;
            if c >= levels.len() || !in_view {
                return;
            }
            let toggle = |now: pb::Level, to: pb::Level| {
                if now == to { pb::Level::Normal } else { to }
            };
            if resp.clicked() {
                levels[c] = toggle(levels[c], pb::Level::Good);
            } else if resp.secondary_clicked() {
                levels[c] = toggle(levels[c], pb::Level::Bad);
            }
        } else if !ui.ctx().egui_wants_keyboard_input() {
            let keys = [Key::Num1, Key::Num2, Key::Num3, Key::Num4, Key::Num5];
            for (k, key) in keys.iter().enumerate() {
                if ui.input(|i| i.key_pressed(*key)) {
                    self.set_score(c, k as u32 + 1);
                }
            }
        }
    }

    fn cell_color(&self, scale: RatingScale, k: Kind) -> Color32 {
        let i = match k {
            Kind::Candidate(i) => i,
            Kind::Best => return BEST_BG,
            Kind::Preview => return CELL_BG,
        };
        if scale == RatingScale::Levels {
            return match self
                .session
                .levels
                .get(i)
                .copied()
                .unwrap_or(pb::Level::Normal)
            {
                pb::Level::Good => GOOD_BG,
                pb::Level::Bad => BAD_BG,
                pb::Level::Normal => CELL_BG,
            };
        }
        match self.session.scores.get(i).copied().unwrap_or(0) {
            1 => Color32::from_rgb(78, 34, 36),
            2 => Color32::from_rgb(60, 38, 40),
            4 => Color32::from_rgb(36, 58, 44),
            5 => GOOD_BG,
            _ => CELL_BG,
        }
    }

    /// The cell's title above its view and its buttons below.
    fn cell_strips(
        &mut self,
        ui: &mut egui::Ui,
        painter: &egui::Painter,
        c: Rect,
        kind: Kind,
        scale: RatingScale,
    ) {
        let cand = self.candidate(kind);
        let name = |c: &Candidate| {
            if c.label.is_empty() {
                c.motion_id.clone()
            } else {
                c.label.clone()
            }
        };
        let title = match (kind, cand) {
            (Kind::Candidate(i), Some(c)) if c.frames_received < c.num_frames => format!(
                "{} {}  ({}/{})",
                i + 1,
                name(c),
                c.frames_received,
                c.num_frames
            ),
            (Kind::Candidate(i), Some(c)) => format!("{} {}", i + 1, name(c)),
            (Kind::Candidate(i), None) => format!("{} waiting…", i + 1),
            (Kind::Best, _) => match &self.best {
                Some(b) => format!(
                    "{} · generation {} #{}",
                    if b.pinned {
                        "the one (pinned)"
                    } else {
                        "best so far"
                    },
                    b.generation_id,
                    b.index + 1
                ),
                None => String::new(),
            },
            (Kind::Preview, _) => match &self.library.preview {
                Some(p) => format!("preview: {}", p.name),
                None => String::new(),
            },
        };
        let mut job = egui::text::LayoutJob::simple_singleline(
            title,
            egui::FontId::proportional(12.0),
            Color32::from_gray(200),
        );
        job.wrap = egui::text::TextWrapping::truncate_at_width(c.width() - 10.0);
        let galley = painter.layout_job(job);
        painter.galley(c.min + Vec2::new(6.0, 2.0), galley, Color32::from_gray(200));
        let foot = Rect::from_min_max(
            Pos2::new(c.min.x + 4.0, c.max.y - FOOTER + 2.0),
            c.max - Vec2::new(4.0, 2.0),
        );
        let mut child = ui.new_child(
            egui::UiBuilder::new()
                .max_rect(foot)
                .layout(egui::Layout::left_to_right(egui::Align::Center)),
        );
        let can_rate = self.can_rate();
        let mut export = None;
        let mut pin = None;
        match kind {
            Kind::Candidate(i) if scale == RatingScale::Levels => {
                let (t, col) = match self
                    .session
                    .levels
                    .get(i)
                    .copied()
                    .unwrap_or(pb::Level::Normal)
                {
                    pb::Level::Good => ("good", Color32::from_rgb(120, 220, 140)),
                    pb::Level::Bad => ("bad", Color32::from_rgb(240, 120, 110)),
                    pb::Level::Normal => ("normal", Color32::from_gray(150)),
                };
                child.colored_label(col, t);
                if let Some(g) = &self.session.generation {
                    let here = (g.generation_id, i as u32);
                    let pinned = self.session.pin == Some(here);
                    if child
                        .add(egui::Button::selectable(pinned, "pin"))
                        .on_hover_text("Pin this result as the one you were looking for")
                        .clicked()
                    {
                        pin = Some(if pinned { None } else { Some(here) });
                    }
                }
            }
            Kind::Candidate(i) => {
                for s in 1..=5u32 {
                    let sel = self.session.scores.get(i) == Some(&s);
                    let b = child.add_enabled(
                        can_rate || sel,
                        egui::Button::selectable(sel, format!(" {s} ")),
                    );
                    if b.clicked() {
                        self.set_score(i, s);
                    }
                }
            }
            Kind::Best => {
                if let Some(b) = &self.best {
                    let what = match (scale, b.score) {
                        (RatingScale::Levels, 1) => "rated good".to_string(),
                        (RatingScale::Levels, _) => "not rated good".to_string(),
                        _ => format!("rated {}", b.score),
                    };
                    child.weak(what);
                    if b.pinned && child.small_button("unpin").clicked() {
                        pin = Some(None);
                    }
                }
            }
            Kind::Preview => {
                if child.small_button("back to the session").clicked() {
                    self.library.preview = None;
                }
            }
        }
        let target = match kind {
            Kind::Candidate(i) => self
                .session
                .generation
                .as_ref()
                .map(|g| (g.generation_id, i)),
            Kind::Best => self
                .best
                .as_ref()
                .map(|b| (b.generation_id, b.index as usize)),
            Kind::Preview => None,
        };
        if let Some(t) = target {
            child.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                let hover = if kind == Kind::Best {
                    "Export the best candidate so far to the export folder"
                } else {
                    "Export this candidate to the export folder"
                };
                if ui.small_button("BVH").on_hover_text(hover).clicked() {
                    export = Some(t);
                }
            });
        }
        if let Some((g, i)) = export {
            self.export(g, i);
        }
        if let Some(p) = pin {
            self.pin(p);
        }
    }

    /// The first-start hint and the drop-to-upload cue, over the grid.
    fn overlays(&mut self, ui: &mut egui::Ui, area: Rect) {
        let files = ui.input(|i| !i.raw.hovered_files.is_empty());
        if files {
            ui.painter()
                .rect_filled(area, 6.0, Color32::from_black_alpha(160));
            ui.painter().text(
                area.center(),
                egui::Align2::CENTER_CENTER,
                "Drop BVH files to upload them to the library",
                egui::FontId::proportional(22.0),
                Color32::WHITE,
            );
        }
        if !(self.messages.hint && self.can_rate()) {
            return;
        }
        let text = if self.scale() == RatingScale::Levels {
            "Click a cell: good · right click: bad · then Enter to evolve"
        } else {
            "Rate the cells 1-5 (keys over a cell, or its buttons) · then Enter to evolve"
        };
        let size = Vec2::new(area.width().min(560.0), 34.0);
        let rect =
            Rect::from_center_size(Pos2::new(area.center().x, area.max.y - FOOTER - 30.0), size);
        let mut child = ui.new_child(egui::UiBuilder::new().max_rect(rect));
        egui::Frame::popup(child.style()).show(&mut child, |ui| {
            ui.horizontal(|ui| {
                ui.label(egui::RichText::new(text).strong());
                if ui
                    .small_button("×")
                    .on_hover_text("Hide the hint")
                    .clicked()
                {
                    self.messages.hint = false;
                }
            });
        });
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
}
