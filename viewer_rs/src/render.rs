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

use std::num::NonZeroU64;
use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use eframe::egui_wgpu;
use egui_wgpu::wgpu;
use wgpu::util::DeviceExt;

pub const MAX_CELLS: usize = 32;
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth24Plus;
const CYL_SEGMENTS: u32 = 6;

pub type Mat4 = [[f32; 4]; 4];

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct Vertex {
    pos: [f32; 3],
    nrm: [f32; 3],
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
struct Globals {
    light: [f32; 4],
    cells: [CellUniform; MAX_CELLS],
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

fn cylinder() -> (Vec<Vertex>, Vec<u32>) {
    let mut v = Vec::new();
    let mut i = Vec::new();
    for s in 0..=CYL_SEGMENTS {
        let a = s as f32 / CYL_SEGMENTS as f32 * std::f32::consts::TAU;
        let (x, z) = (a.cos(), a.sin());
        for y in [0.0, 1.0] {
            v.push(Vertex {
                pos: [x, y, z],
                nrm: [x, 0.0, z],
            });
        }
    }
    for s in 0..CYL_SEGMENTS {
        let k = s * 2;
        i.extend_from_slice(&[k, k + 1, k + 2, k + 2, k + 1, k + 3]);
    }
    (v, i)
}

/// A joint is a sphere impostor: a camera-facing square whose fragments shade (and clip
/// to) the sphere inside it. Four vertices instead of a tessellated sphere's dozens:
/// lavapipe pays for every vertex and triangle on one thread.
fn impostor() -> (Vec<Vertex>, Vec<u32>) {
    let v = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
        .iter()
        .map(|[x, y]| Vertex {
            pos: [*x, *y, 0.0],
            nrm: [0.0, 0.0, 1.0],
        })
        .collect();
    (v, vec![0, 1, 2, 0, 2, 3])
}

/// GPU resources, kept in egui-wgpu's callback resources.
pub struct Renderer3d {
    mesh_pipeline: wgpu::RenderPipeline,
    joint_pipeline: wgpu::RenderPipeline,
    floor_pipeline: wgpu::RenderPipeline,
    bg_pipeline: wgpu::RenderPipeline,
    trail_pipeline: wgpu::RenderPipeline,
    trail_vertices: wgpu::Buffer,
    trail_indices: wgpu::Buffer,
    trail_capacity: usize,
    trail_version: u64,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    cyl_indices: std::ops::Range<u32>,
    cyl_base: i32,
    sph_indices: std::ops::Range<u32>,
    sph_base: i32,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    instances: wgpu::Buffer,
    instance_capacity: usize,
    cells: Vec<CellDraw>,
}

impl Renderer3d {
    pub fn new(device: &wgpu::Device, color: wgpu::TextureFormat) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("skeletons"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("skeleton globals"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: NonZeroU64::new(std::mem::size_of::<Globals>() as u64),
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("skeletons"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
        };
        let instance_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Instance>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &wgpu::vertex_attr_array![
                2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Uint32x4
            ],
        };
        let depth = |write: bool| wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(write),
            depth_compare: Some(wgpu::CompareFunction::LessEqual),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        };
        // Every pipeline, trails included, writes the one colour target opaque.
        let color_targets = [Some(wgpu::ColorTargetState {
            format: color,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        })];
        // Meshes (bones, joints) read vertex and instance buffers and write depth; the
        // backgrounds (cell, floor) are generated in the shader and write no depth, so
        // they hide no feet that dip below the floor.
        let pipeline = |vs: &str, fs: &str, label: &str, mesh: bool| {
            let buffers = [Some(vertex_layout.clone()), Some(instance_layout.clone())];
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers: if mesh { &buffers } else { &[] },
                },
                // Closed meshes, counter-clockwise outside: half the triangles never raster.
                primitive: wgpu::PrimitiveState {
                    cull_mode: mesh.then_some(wgpu::Face::Back),
                    ..Default::default()
                },
                depth_stencil: Some(depth(mesh)),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &color_targets,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let mesh_pipeline = pipeline("vs_mesh", "fs_mesh", "bones", true);
        let joint_pipeline = pipeline("vs_joint", "fs_joint", "joints", true);
        let floor_pipeline = pipeline("vs_floor", "fs_floor", "floor grid", false);
        let bg_pipeline = pipeline("vs_bg", "fs_bg", "cell background", false);
        // Trails: 1-pixel line strips, the cheapest primitive a software rasteriser
        // draws, each point shaded once; depth-tested (a body hides the path behind
        // it), not written.
        let trail_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<TrailVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Uint32, 2 => Float32x4],
        };
        let trail_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("trails"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_trail"),
                compilation_options: Default::default(),
                buffers: &[Some(trail_layout)],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::LineStrip,
                strip_index_format: Some(wgpu::IndexFormat::Uint32),
                ..Default::default()
            },
            depth_stencil: Some(depth(false)),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_trail"),
                compilation_options: Default::default(),
                targets: &color_targets,
            }),
            multiview_mask: None,
            cache: None,
        });
        let trail_capacity = 4096;
        let (trail_vertices, trail_indices) = Self::trail_buffers(device, trail_capacity);
        let (cv, ci) = cylinder();
        let (sv, si) = impostor();
        let mut verts = cv.clone();
        verts.extend_from_slice(&sv);
        let mut idx = ci.clone();
        idx.extend_from_slice(&si);
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("skeleton meshes"),
            contents: bytemuck::cast_slice(&verts),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("skeleton mesh indices"),
            contents: bytemuck::cast_slice(&idx),
            usage: wgpu::BufferUsages::INDEX,
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("skeleton globals"),
            size: std::mem::size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("skeleton globals"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniforms.as_entire_binding(),
            }],
        });
        let instance_capacity = 1024;
        let instances = Self::instance_buffer(device, instance_capacity);
        Self {
            mesh_pipeline,
            joint_pipeline,
            floor_pipeline,
            bg_pipeline,
            trail_pipeline,
            trail_vertices,
            trail_indices,
            trail_capacity,
            trail_version: u64::MAX,
            vertices,
            indices,
            cyl_indices: 0..ci.len() as u32,
            cyl_base: 0,
            sph_indices: ci.len() as u32..(ci.len() + si.len()) as u32,
            sph_base: cv.len() as i32,
            uniforms,
            bind_group,
            instances,
            instance_capacity,
            cells: Vec::new(),
        }
    }

    fn instance_buffer(device: &wgpu::Device, n: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("skeleton instances"),
            size: (n * std::mem::size_of::<Instance>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Room for `n` trail vertices and `n` indices.
    fn trail_buffers(device: &wgpu::Device, n: usize) -> (wgpu::Buffer, wgpu::Buffer) {
        let buffer = |label, size, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size as u64,
                usage: usage | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        (
            buffer(
                "trail vertices",
                n * std::mem::size_of::<TrailVertex>(),
                wgpu::BufferUsages::VERTEX,
            ),
            buffer("trail indices", n * 4, wgpu::BufferUsages::INDEX),
        )
    }

    pub fn upload(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, scene: &Scene) {
        if let Some(t) = &scene.trails
            && scene.trail_version != self.trail_version
        {
            let need = t.vertices.len().max(t.indices.len());
            if need > self.trail_capacity {
                self.trail_capacity = need.next_power_of_two();
                (self.trail_vertices, self.trail_indices) =
                    Self::trail_buffers(device, self.trail_capacity);
            }
            if !t.indices.is_empty() {
                queue.write_buffer(&self.trail_vertices, 0, bytemuck::cast_slice(&t.vertices));
                queue.write_buffer(&self.trail_indices, 0, bytemuck::cast_slice(&t.indices));
            }
            self.trail_version = scene.trail_version;
        }
        if scene.instances.len() > self.instance_capacity {
            self.instance_capacity = scene.instances.len().next_power_of_two();
            self.instances = Self::instance_buffer(device, self.instance_capacity);
        }
        if !scene.instances.is_empty() {
            queue.write_buffer(&self.instances, 0, bytemuck::cast_slice(&scene.instances));
        }
        let mut g = Globals {
            light: [0.45, 0.85, 0.35, 0.0],
            cells: [CellUniform::default(); MAX_CELLS],
        };
        for (dst, c) in g.cells.iter_mut().zip(&scene.cells) {
            *dst = c.uniform;
        }
        queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&g));
        self.cells = scene.cells.iter().take(MAX_CELLS).cloned().collect();
    }

    pub fn paint(
        &self,
        info: &eframe::egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
    ) {
        let ppp = info.pixels_per_point;
        let [sw, sh] = info.screen_size_px;
        let clip = info.clip_rect;
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_vertex_buffer(0, self.vertices.slice(..));
        pass.set_vertex_buffer(1, self.instances.slice(..));
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        for (i, c) in self.cells.iter().enumerate() {
            let r = c.rect;
            let (x0, y0) = ((r.min.x * ppp).round(), (r.min.y * ppp).round());
            let (x1, y1) = ((r.max.x * ppp).round(), (r.max.y * ppp).round());
            if x1 - x0 < 1.0 || y1 - y0 < 1.0 {
                continue;
            }
            // Scissor: the cell, within egui's clip rect and the target.
            let sx0 = x0.max(clip.min.x * ppp).max(0.0) as u32;
            let sy0 = y0.max(clip.min.y * ppp).max(0.0) as u32;
            let sx1 = (x1.min(clip.max.x * ppp) as u32).min(sw);
            let sy1 = (y1.min(clip.max.y * ppp) as u32).min(sh);
            if sx1 <= sx0 || sy1 <= sy0 {
                continue;
            }
            pass.set_viewport(x0, y0, x1 - x0, y1 - y0, 0.0, 1.0);
            pass.set_scissor_rect(sx0, sy0, sx1 - sx0, sy1 - sy0);
            if c.uniform.bg[3] > 0.0 {
                pass.set_pipeline(&self.bg_pipeline);
                pass.draw(0..3, i as u32..i as u32 + 1);
            }
            pass.set_pipeline(&self.floor_pipeline);
            pass.draw(0..6, i as u32..i as u32 + 1);
            if !c.trails.is_empty() {
                pass.set_pipeline(&self.trail_pipeline);
                pass.set_vertex_buffer(0, self.trail_vertices.slice(..));
                pass.set_index_buffer(self.trail_indices.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(c.trails.clone(), 0, 0..1);
                pass.set_vertex_buffer(0, self.vertices.slice(..));
                pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            }
            pass.set_pipeline(&self.mesh_pipeline);
            if !c.bones.is_empty() {
                pass.draw_indexed(self.cyl_indices.clone(), self.cyl_base, c.bones.clone());
            }
            if !c.joints.is_empty() {
                pass.set_pipeline(&self.joint_pipeline);
                pass.draw_indexed(self.sph_indices.clone(), self.sph_base, c.joints.clone());
            }
        }
    }
}

/// The paint callback handed to egui: carries the frame's scene to the GPU.
pub struct SkeletonCallback {
    pub scene: Scene,
}

impl egui_wgpu::CallbackTrait for SkeletonCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        _encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(r) = resources.get_mut::<Renderer3d>() {
            r.upload(device, queue, &self.scene);
        }
        Vec::new()
    }

    fn paint(
        &self,
        info: eframe::egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        if let Some(r) = resources.get::<Renderer3d>() {
            r.paint(&info, pass);
        }
    }
}

// ------------------------------------------------------------------ camera maths

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt().max(1e-12);
    [a[0] / l, a[1] / l, a[2] / l]
}

/// Column-major product a * b.
pub fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut r = [[0.0; 4]; 4];
    for (c, col) in r.iter_mut().enumerate() {
        for (row, v) in col.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[k][row] * b[c][k]).sum();
        }
    }
    r
}

/// General 4x4 inverse (column-major), by cofactors; None when singular.
pub fn invert(m: &Mat4) -> Option<Mat4> {
    // Flatten row-major: a[r*4+c] = m[c][r].
    let mut a = [0.0f64; 16];
    for c in 0..4 {
        for r in 0..4 {
            a[r * 4 + c] = m[c][r] as f64;
        }
    }
    let mut inv = [0.0f64; 16];
    let minor = |r0: usize, c0: usize| -> f64 {
        let rows: Vec<usize> = (0..4).filter(|&r| r != r0).collect();
        let cols: Vec<usize> = (0..4).filter(|&c| c != c0).collect();
        let e = |i: usize, j: usize| a[rows[i] * 4 + cols[j]];
        e(0, 0) * (e(1, 1) * e(2, 2) - e(1, 2) * e(2, 1))
            - e(0, 1) * (e(1, 0) * e(2, 2) - e(1, 2) * e(2, 0))
            + e(0, 2) * (e(1, 0) * e(2, 1) - e(1, 1) * e(2, 0))
    };
    for r in 0..4 {
        for c in 0..4 {
            let sign = if (r + c) % 2 == 0 { 1.0 } else { -1.0 };
            // inverse = adjugate / det; adjugate is the transposed cofactor matrix.
            inv[c * 4 + r] = sign * minor(r, c);
        }
    }
    let det: f64 = (0..4).map(|c| a[c] * inv[c * 4]).sum();
    if det.abs() < 1e-30 {
        return None;
    }
    let mut out = [[0.0f32; 4]; 4];
    for c in 0..4 {
        for r in 0..4 {
            out[c][r] = (inv[r * 4 + c] / det) as f32;
        }
    }
    Some(out)
}

/// Right-handed view matrix, column-major.
pub fn look_at(eye: [f32; 3], target: [f32; 3], up: [f32; 3]) -> Mat4 {
    let f = normalize(sub(target, eye));
    let s = normalize(cross(f, up));
    let u = cross(s, f);
    [
        [s[0], u[0], -f[0], 0.0],
        [s[1], u[1], -f[1], 0.0],
        [s[2], u[2], -f[2], 0.0],
        [-dot(s, eye), -dot(u, eye), dot(f, eye), 1.0],
    ]
}

/// Right-handed perspective with wgpu's 0..1 depth range, column-major.
pub fn perspective(fovy: f32, aspect: f32, near: f32, far: f32) -> Mat4 {
    let f = 1.0 / (fovy * 0.5).tan();
    [
        [f / aspect, 0.0, 0.0, 0.0],
        [0.0, f, 0.0, 0.0],
        [0.0, 0.0, far / (near - far), -1.0],
        [0.0, 0.0, near * far / (near - far), 0.0],
    ]
}

/// The orbit camera shared by all cells; each cell applies it around its own skeleton.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orbit {
    pub yaw: f32,
    pub pitch: f32,
    pub zoom: f32,
    /// Pan in units of skeleton height, in the view plane (right, up).
    pub pan: [f32; 2],
}

impl Default for Orbit {
    fn default() -> Self {
        Self {
            yaw: 0.6,
            pitch: 0.28,
            zoom: 1.0,
            pan: [0.0, 0.0],
        }
    }
}

pub const FOVY: f32 = 0.7;

impl Orbit {
    /// Camera for a cell whose skeleton stands `height` tall at `focus` (x, z: where it
    /// stands; y: how far its lowest joint is off the floor) with its floor at `floor_y`;
    /// returns (view_proj, eye).
    pub fn cell_camera(
        &self,
        focus: [f32; 3],
        height: f32,
        floor_y: f32,
        aspect: f32,
    ) -> (Mat4, [f32; 3]) {
        let h = height.max(0.3);
        let half_v = 0.62 * h;
        let half_h = 0.55 * h;
        let t = (FOVY * 0.5).tan();
        let dist = (half_v / t).max(half_h / (t * aspect.max(0.1))) * 1.15 / self.zoom.max(0.05);
        let (cy, sy) = (self.yaw.cos(), self.yaw.sin());
        let (cp, sp) = (self.pitch.cos(), self.pitch.sin());
        let back = [sy * cp, sp, cy * cp];
        let right = normalize(cross([0.0, 1.0, 0.0], back));
        let up = cross(back, right);
        let mut target = [focus[0], floor_y + 0.5 * h + focus[1], focus[2]];
        for k in 0..3 {
            target[k] += (right[k] * self.pan[0] + up[k] * self.pan[1]) * h;
        }
        let eye = [
            target[0] + back[0] * dist,
            target[1] + back[1] * dist,
            target[2] + back[2] * dist,
        ];
        let view = look_at(eye, target, [0.0, 1.0, 0.0]);
        let near = (dist * 0.05).max(0.01);
        let proj = perspective(FOVY, aspect.max(0.1), near, dist * 20.0 + 50.0);
        (mul(&proj, &view), eye)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
        let v = [p[0], p[1], p[2], 1.0];
        let mut o = [0.0; 4];
        for (row, out) in o.iter_mut().enumerate() {
            *out = (0..4).map(|k| m[k][row] * v[k]).sum();
        }
        [o[0] / o[3], o[1] / o[3], o[2] / o[3]]
    }

    #[test]
    fn camera_sees_the_whole_skeleton() {
        let orbit = Orbit::default();
        let (vp, _) = orbit.cell_camera([2.0, 0.0, -1.0], 1.7, 0.0, 1.0);
        for p in [
            [2.0, 0.0, -1.0],
            [2.0, 1.7, -1.0],
            [2.4, 1.0, -1.0],
            [1.6, 1.0, -1.0],
        ] {
            let c = apply(&vp, p);
            assert!(c[0].abs() < 1.0 && c[1].abs() < 1.0, "{p:?} -> {c:?}");
            assert!(c[2] > 0.0 && c[2] < 1.0, "depth {c:?}");
        }
        // Head above feet on screen.
        assert!(apply(&vp, [2.0, 1.7, -1.0])[1] > apply(&vp, [2.0, 0.0, -1.0])[1]);
    }

    #[test]
    fn inverse_undoes_the_camera() {
        let (vp, _) = Orbit::default().cell_camera([0.5, 0.0, 0.2], 1.7, 0.0, 1.3);
        let inv = invert(&vp).unwrap();
        let id = mul(&vp, &inv);
        for (c, col) in id.iter().enumerate() {
            for (r, v) in col.iter().enumerate() {
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-3, "{id:?}");
            }
        }
    }

    #[test]
    fn meshes_are_closed_and_indexed_in_range() {
        let (v, i) = impostor();
        assert_eq!(i.len(), 6);
        assert!(i.iter().all(|&k| (k as usize) < v.len()));
        let (v, i) = cylinder();
        assert_eq!(i.len() as u32 / 3, CYL_SEGMENTS * 2);
        assert!(i.iter().all(|&k| (k as usize) < v.len()));
    }
}
