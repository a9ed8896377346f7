//! What the GPU draws for each cell: bone and joint instances at the playback time, the
//! cell's camera, and (toggled) the trails, which are rebuilt only when frames arrive.

use std::ops::Range;
use std::sync::Arc;

use eframe::egui::{Color32, Rect};

use super::{BONE_COLOR, CELL_BG};
use crate::model::Candidate;
use crate::render::{
    CellDraw, CellUniform, Instance, Orbit, RESTART, Scene, TrailMesh, TrailVertex,
};
use crate::trails::{self, Traced};

const JOINT_COLOR: [f32; 3] = [0.97, 0.92, 0.82];
/// Hues nothing else in a cell uses (the bones are orange, backgrounds dark), so a
/// person (and the pixel test) tells them apart at a glance.
pub const TRAIL_COLORS: [(Traced, [f32; 3]); 3] = [
    (Traced::Root, [0.55, 0.95, 0.35]),
    (Traced::Hand, [0.25, 0.85, 1.0]),
    (Traced::Foot, [0.95, 0.35, 0.95]),
];
/// Points per path: enough for a smooth curve over a few seconds, few enough that 8
/// cells of 5 paths stay ~2k vertices (lavapipe shades vertices on one thread).
const TRAIL_POINTS: usize = 48;

/// One cell of the grid: where, what, on which background.
pub struct CellContent<'a> {
    pub view: Rect,
    pub candidate: Option<&'a Candidate>,
    pub bg: Color32,
    /// Identifies the candidate (which stream, generation, index) for the trail cache.
    pub key: String,
}

#[derive(Default)]
pub struct SceneCache {
    pose: Vec<[f32; 3]>,
    trail_keys: Vec<(String, u32)>,
    trails: Option<Arc<TrailMesh>>,
    ranges: Vec<Range<u32>>,
    version: u64,
}

fn trail_color(kind: Traced) -> [f32; 3] {
    TRAIL_COLORS
        .iter()
        .find(|(k, _)| *k == kind)
        .map(|(_, c)| *c)
        .unwrap_or([1.0, 1.0, 1.0])
}

impl SceneCache {
    /// The trails of `cells`, rebuilt when a cell's candidate or its frames changed.
    fn trails(&mut self, cells: &[CellContent]) {
        let keys: Vec<(String, u32)> = cells
            .iter()
            .map(|c| {
                (
                    c.key.clone(),
                    c.candidate.map(|c| c.frames_received).unwrap_or(0),
                )
            })
            .collect();
        if self.trails.is_some() && keys == self.trail_keys {
            return;
        }
        let mut mesh = TrailMesh::default();
        let mut ranges = Vec::with_capacity(cells.len());
        for (i, cell) in cells.iter().enumerate() {
            let start = mesh.indices.len() as u32;
            if let Some(c) = cell.candidate {
                for (joint, kind) in trails::traced_joints(c) {
                    let color = trail_color(kind);
                    let path = trails::path(c, joint, TRAIL_POINTS);
                    if path.len() < 2 {
                        continue;
                    }
                    let n = (path.len() - 1) as f32;
                    for (k, p) in path.iter().enumerate() {
                        // Brighter towards the end of the loop: the path's direction.
                        let f = 0.5 + 0.5 * k as f32 / n;
                        mesh.indices.push(mesh.vertices.len() as u32);
                        mesh.vertices.push(TrailVertex {
                            pos: *p,
                            cell: i as u32,
                            color: [color[0] * f, color[1] * f, color[2] * f, 1.0],
                        });
                    }
                    mesh.indices.push(RESTART);
                }
            }
            ranges.push(start..mesh.indices.len() as u32);
        }
        self.trail_keys = keys;
        self.trails = Some(Arc::new(mesh));
        self.ranges = ranges;
        self.version += 1;
    }
}

/// Instances and cameras for every cell at playback time `t`.
/// Trail vertices in the last built mesh (0 with trails off).
pub fn trail_vertices(scene: &Scene) -> u32 {
    scene
        .trails
        .as_ref()
        .map(|t| t.vertices.len() as u32)
        .unwrap_or(0)
}

pub fn build(
    cache: &mut SceneCache,
    cells: &[CellContent],
    t: f64,
    orbit: &Orbit,
    trails_on: bool,
) -> Scene {
    let mut scene = Scene::default();
    if trails_on {
        cache.trails(cells);
        scene.trails = cache.trails.clone();
        scene.trail_version = cache.version;
    }
    for (i, cell) in cells.iter().enumerate() {
        let bones_start = scene.instances.len() as u32;
        let mut focus = [0.0, 0.0, 0.0];
        let mut height = 1.7;
        let mut floor_y = 0.0;
        let mut joints_start = bones_start;
        if let Some(c) = cell.candidate
            && c.pose_at(t, &mut cache.pose)
        {
            height = c.height;
            floor_y = if c.floor_y.is_finite() {
                c.floor_y
            } else {
                0.0
            };
            // Follow the root across the floor, and up when the whole body leaves
            // the floor (a jump), so the figure stays in its cell.
            let lowest = cache
                .pose
                .iter()
                .map(|p| p[1])
                .fold(f32::INFINITY, f32::min);
            let lift = (lowest - floor_y).max(0.0);
            if let Some(r) = c.root_at(t) {
                focus = [r[0], lift, r[2]];
            }
            joints_start = bones_start + push_skeleton(&mut scene, c, &cache.pose, i as u32);
        }
        let end = scene.instances.len() as u32;
        let aspect = cell.view.width() / cell.view.height().max(1.0);
        let (view_proj, eye) = orbit.cell_camera(focus, height, floor_y, aspect);
        let bg = cell.bg.to_normalized_gamma_f32();
        scene.cells.push(CellDraw {
            rect: cell.view,
            uniform: CellUniform {
                view_proj,
                inv_view_proj: crate::render::invert(&view_proj).unwrap_or_default(),
                eye: [eye[0], eye[1], eye[2], 1.0],
                floor: [focus[0], floor_y, focus[2], height * 2.5],
                // w = 1: paint the background (the clear colour is not it).
                bg: [
                    bg[0],
                    bg[1],
                    bg[2],
                    if cell.bg == CELL_BG { 0.0 } else { 1.0 },
                ],
            },
            bones: bones_start..joints_start,
            joints: joints_start..end,
            trails: if trails_on {
                cache.ranges.get(i).cloned().unwrap_or(0..0)
            } else {
                0..0
            },
        });
    }
    scene
}

/// Bones (every joint but the root, to its parent), then joints; a static reference
/// root (`Candidate::reference_root`) and its bone are left out. Returns the bones.
fn push_skeleton(scene: &mut Scene, c: &Candidate, pose: &[[f32; 3]], cell: u32) -> u32 {
    let r = c.height * 0.02;
    let reference = c.reference_root();
    let mut bones = 0;
    for (j, &p) in c.parents.iter().enumerate() {
        if p < 0 || (reference && p == 0) {
            continue;
        }
        bones += 1;
        let (a, b) = (pose[p as usize], pose[j]);
        let end = c.is_end_site[j];
        scene.instances.push(Instance {
            a: [a[0], a[1], a[2], r],
            b: [b[0], b[1], b[2], if end { r * 0.55 } else { r * 0.8 }],
            color: [BONE_COLOR[0], BONE_COLOR[1], BONE_COLOR[2], 1.0],
            meta: [cell, 0, 0, 0],
        });
    }
    for (j, p) in pose.iter().enumerate() {
        if reference && j == 0 {
            continue;
        }
        let rad = if c.is_end_site[j] { r * 0.9 } else { r * 1.45 };
        scene.instances.push(Instance {
            a: [p[0], p[1], p[2], rad],
            b: [p[0], p[1], p[2], rad],
            color: [JOINT_COLOR[0], JOINT_COLOR[1], JOINT_COLOR[2], 1.0],
            meta: [cell, 1, 0, 0],
        });
    }
    bones
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Generation;
    use crate::pb;
    use eframe::egui::{Pos2, Vec2};

    /// A walk under a static reference root at the origin, as a real archive has it.
    fn walker() -> Candidate {
        let nj = 4;
        let mut g = Generation::new(0);
        let mut chunk = |part| {
            g.apply(&pb::MotionChunk {
                candidate_index: 0,
                candidate_count: 1,
                generation_id: 0,
                part: Some(part),
            })
            .unwrap()
        };
        chunk(pb::motion_chunk::Part::Header(pb::CandidateHeader {
            skeleton: Some(pb::Skeleton {
                joint_names: (0..nj).map(|j| format!("j{j}")).collect(),
                parents: vec![-1, 0, 1, 1],
                is_end_site: vec![false; nj],
                rest_offsets: vec![0; nj * 12],
            }),
            frame_time: 0.1,
            num_frames: 20,
            ..Default::default()
        }));
        let mut pos = Vec::new();
        for f in 0..20 {
            let x = 2.0 + 0.2 * f as f32;
            pos.extend([0.0, 0.0, 0.0]);
            pos.extend([x, 1.0, 0.0, x, 1.6, 0.0, x, 0.0, 0.1]);
        }
        chunk(pb::motion_chunk::Part::Frames(pb::FrameChunk {
            first_frame: 0,
            num_frames: 20,
            num_joints: nj as u32,
            positions: pos.iter().flat_map(|v: &f32| v.to_le_bytes()).collect(),
            ..Default::default()
        }));
        g.candidates[0].take().unwrap()
    }

    #[test]
    fn nothing_is_drawn_at_the_origin_for_a_static_reference_root() {
        let c = walker();
        let mut cache = SceneCache::default();
        let cells = [CellContent {
            view: Rect::from_min_size(Pos2::ZERO, Vec2::new(320.0, 240.0)),
            candidate: Some(&c),
            bg: CELL_BG,
            key: "walker".into(),
        }];
        for t in [0.0, 0.7, 1.9] {
            let scene = build(&mut cache, &cells, t, &Orbit::default(), false);
            let near_origin = |p: &[f32; 4]| p[0].abs() + p[1].abs() + p[2].abs() < 0.5;
            assert!(
                !scene
                    .instances
                    .iter()
                    .any(|i| near_origin(&i.a) || near_origin(&i.b)),
                "an instance reaches the origin at t={t}"
            );
            // Two bones (hips-head, hips-foot) and three joints: the root is gone.
            assert_eq!(scene.instances.len(), 5);
            let focus = scene.cells[0].uniform.floor;
            assert!(focus[0] > 1.9, "the camera stays on the body: {focus:?}");
        }
    }
}
