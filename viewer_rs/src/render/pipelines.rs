//! `Renderer3d`: the GPU resources made once when the window opens (the shader, one
//! pipeline per kind of thing drawn, the meshes, the uniform and instance buffers), kept
//! in egui-wgpu's callback resources.

use std::num::NonZeroU64;

use eframe::egui_wgpu::wgpu;
use wgpu::util::DeviceExt;

use super::DEPTH_FORMAT;
use super::mesh::{cylinder, impostor};
use super::scene::{CellDraw, Globals, Instance, TrailVertex, Vertex};

/// GPU resources, kept in egui-wgpu's callback resources.
pub struct Renderer3d {
    pub(super) mesh_pipeline: wgpu::RenderPipeline,
    pub(super) joint_pipeline: wgpu::RenderPipeline,
    pub(super) floor_pipeline: wgpu::RenderPipeline,
    pub(super) bg_pipeline: wgpu::RenderPipeline,
    pub(super) trail_pipeline: wgpu::RenderPipeline,
    pub(super) trail_vertices: wgpu::Buffer,
    pub(super) trail_indices: wgpu::Buffer,
    pub(super) trail_capacity: usize,
    pub(super) trail_version: u64,
    pub(super) vertices: wgpu::Buffer,
    pub(super) indices: wgpu::Buffer,
    pub(super) cyl_indices: std::ops::Range<u32>,
    pub(super) cyl_base: i32,
    pub(super) sph_indices: std::ops::Range<u32>,
    pub(super) sph_base: i32,
    pub(super) uniforms: wgpu::Buffer,
    pub(super) bind_group: wgpu::BindGroup,
    pub(super) instances: wgpu::Buffer,
    pub(super) instance_capacity: usize,
    pub(super) cells: Vec<CellDraw>,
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

    pub(super) fn instance_buffer(device: &wgpu::Device, n: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("skeleton instances"),
            size: (n * std::mem::size_of::<Instance>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Room for `n` trail vertices and `n` indices.
    pub(super) fn trail_buffers(device: &wgpu::Device, n: usize) -> (wgpu::Buffer, wgpu::Buffer) {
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
}
