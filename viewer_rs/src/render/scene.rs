//! What one frame draws, in the layouts the shader reads: per-instance bones and joints,
//! per-cell cameras, trail line strips. Built by the UI (`app/scene.rs`), uploaded by
//! `draw.rs`.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use super::MAX_CELLS;
use super::camera::Mat4;
use super::mesh::CYL_SEGMENTS;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct Vertex {
    pub(super) pos: [f32; 3],
    pub(super) nrm: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct Instance {
    pub a: [f32; 4],
    pub b: [f32; 4],
    pub color: [f32; 4],
    pub meta: [u32; 4],
}

/// A point of a trail (trails are line strips, one per path, split by primitive restart).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default, PartialEq)]
pub struct TrailVertex {
    pub pos: [f32; 3],
    pub cell: u32,
    pub color: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct CellUniform {
    pub view_proj: Mat4,
    pub inv_view_proj: Mat4,
    pub eye: [f32; 4],
    pub floor: [f32; 4],
    pub bg: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct Globals {
    pub(super) light: [f32; 4],
    pub(super) cells: [CellUniform; MAX_CELLS],
}

/// One cell to draw: where on screen (egui points) and what.
#[derive(Clone, Debug)]
pub struct CellDraw {
    pub rect: eframe::egui::Rect,
    pub uniform: CellUniform,
    pub bones: std::ops::Range<u32>,
    pub joints: std::ops::Range<u32>,
    /// Indices of the scene's trail mesh drawn in this cell.
    pub trails: std::ops::Range<u32>,
}

/// Line strips: `indices` lists each path's vertices, then `RESTART`.
#[derive(Clone, Debug, Default)]
pub struct TrailMesh {
    pub vertices: Vec<TrailVertex>,
    pub indices: Vec<u32>,
}

/// Ends one line strip and starts the next within a draw (primitive restart).
pub const RESTART: u32 = u32::MAX;

/// Everything one frame draws; built by the UI, uploaded in `prepare`.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    pub cells: Vec<CellDraw>,
    pub instances: Vec<Instance>,
    /// Every cell's trails; uploaded only when `trail_version` changes (they change
    /// when frames arrive, not every frame).
    pub trails: Option<Arc<TrailMesh>>,
    pub trail_version: u64,
}

impl Scene {
    pub fn triangles(&self) -> u64 {
        let cyl = (CYL_SEGMENTS * 2) as u64;
        let sph = 2u64;
        self.cells
            .iter()
            .map(|c| 3 + c.bones.len() as u64 * cyl + c.joints.len() as u64 * sph)
            .sum()
    }
}
