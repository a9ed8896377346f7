//! The 3D part: one egui paint callback that draws every cell's floor and skeleton in
//! egui's own render pass. Bones are instanced tapered cylinders, joints instanced
//! sphere impostors; each cell gets its own viewport and scissor, and its camera from a uniform
//! array indexed by the instance's cell number.
//!
//! Budget: lavapipe on 2 cores pays dearly per vertex and triangle (its geometry stage
//! is single-threaded) and per pixel, so: unrated cells' background is the pass's clear
//! colour (no fill), the floor is a square on the floor plane (only floor pixels shaded),
//! bones are lit per vertex and back-face culled, joints are 4-vertex sphere impostors. A
//! 38-joint skeleton (31 joints + 7 end sites) is 37 bones x 12 + 38 joints x 2 = 520
//! triangles, so 8 cells are ~4.2k triangles.
//!
//! - `scene.rs`: what one frame draws (cells, instances, trails) in the GPU's layouts;
//! - `mesh.rs`: the two meshes every skeleton is made of (bone cylinder, joint impostor);
//! - `pipelines.rs`: `Renderer3d`, the GPU resources made once (shader, pipelines, buffers);
//! - `draw.rs`: each frame: upload the scene, draw every cell; the paint callback;
//! - `camera.rs`: the orbit camera and its matrix maths.

mod camera;
mod draw;
mod mesh;
mod pipelines;
mod scene;

use eframe::egui_wgpu::wgpu;

pub use camera::{FOVY, Mat4, Orbit, invert, look_at, mul, perspective};
pub use draw::SkeletonCallback;
pub use pipelines::Renderer3d;
pub use scene::{CellDraw, CellUniform, Instance, RESTART, Scene, TrailMesh, TrailVertex, Vertex};

/// Cells one frame can draw: the size of the cameras' uniform array.
pub const MAX_CELLS: usize = 32;
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth24Plus;
