//! Rendering the whole window with no display: the same egui interface and the same
//! paint callback, into a texture, for screenshots, benchmarks and scripted tests.

use std::path::Path;

use eframe::egui;
use eframe::egui_wgpu;
use egui_wgpu::wgpu;

use crate::app::App;
use crate::render::{DEPTH_FORMAT, Renderer3d};

pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// Picks a real GPU when there is one, else a software one (lavapipe in CI).
pub fn pick_adapter(adapters: &[wgpu::Adapter]) -> Option<wgpu::Adapter> {
    let rank = |a: &wgpu::Adapter| match a.get_info().device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    adapters.iter().min_by_key(|a| rank(a)).cloned()
}

pub fn instance_descriptor() -> wgpu::InstanceDescriptor {
    let mut d = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    d.backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN);
    d
}

pub struct Offscreen {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter_name: String,
    renderer: egui_wgpu::Renderer,
    color: wgpu::Texture,
    depth: wgpu::TextureView,
    pub size: [u32; 2],
    pub ctx: egui::Context,
    time: f64,
    /// Wait only for the previous frame (throughput) instead of this one (latency).
    pub pipelined: bool,
    in_flight: Option<wgpu::SubmissionIndex>,
    /// What the frames so far cost on the CPU before the GPU's work (benchmarks).
    pub stats: FrameStats,
}

/// Sums over frames of the interface's own work (egui's layout and tessellation, on the
/// UI thread) and the triangles egui hands the GPU, apart from the skeletons: what a
/// panel adds to a frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameStats {
    pub frames: u64,
    pub ui_seconds: f64,
    pub tessellate_seconds: f64,
    pub egui_triangles: u64,
}

impl Offscreen {
    pub fn new(width: u32, height: u32) -> Result<Self, String> {
        let instance = wgpu::Instance::new(instance_descriptor());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let adapter = pick_adapter(&adapters).ok_or(
            "No Vulkan device found. Install a Vulkan driver (on Debian: mesa-vulkan-drivers \
             for the lavapipe software renderer) and libvulkan1.",
        )?;
        let adapter_name = adapter.get_info().name;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("iec-motion offscreen"),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| format!("cannot open the GPU device {adapter_name}: {e}"))?;
        let mut renderer = egui_wgpu::Renderer::new(
            &device,
            COLOR_FORMAT,
            egui_wgpu::RendererOptions {
                msaa_samples: 1,
                depth_stencil_format: Some(DEPTH_FORMAT),
                dithering: false,
                predictable_texture_filtering: true,
            },
        );
        renderer
            .callback_resources
            .insert(Renderer3d::new(&device, COLOR_FORMAT));
        // The two render targets differ only in format and use.
        let target = |label: &str, format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let color = target(
            "offscreen colour",
            COLOR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        );
        let depth = target(
            "offscreen depth",
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        )
        .create_view(&Default::default());
        let ctx = egui::Context::default();
        ctx.set_visuals(egui::Visuals::dark());
        Ok(Self {
            device,
            queue,
            adapter_name,
            renderer,
            color,
            depth,
            size: [width, height],
            ctx,
            time: 0.0,
            pipelined: false,
            in_flight: None,
            stats: FrameStats::default(),
        })
    }

    /// Runs the interface once with `events` as input and renders it; waits for the GPU.
    pub fn frame(&mut self, app: &mut App, events: Vec<egui::Event>, dt: f64) {
        self.time += dt;
        let [w, h] = self.size;
        let mut raw = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(
                egui::Pos2::ZERO,
                egui::vec2(w as f32, h as f32),
            )),
            time: Some(self.time),
            predicted_dt: dt as f32,
            events,
            focused: true,
            ..Default::default()
        };
        if let Some(v) = raw.viewports.get_mut(&egui::ViewportId::ROOT) {
            v.native_pixels_per_point = Some(1.0);
        }
        let t0 = std::time::Instant::now();
        let out = self.ctx.run_ui(raw, |ui| app.ui(ui));
        let t1 = std::time::Instant::now();
        for (id, deltas) in &out.textures_delta.set {
            for delta in deltas {
                self.renderer
                    .update_texture(&self.device, &self.queue, *id, delta);
            }
        }
        let jobs = self.ctx.tessellate(out.shapes, out.pixels_per_point);
        self.stats.frames += 1;
        self.stats.ui_seconds += (t1 - t0).as_secs_f64();
        self.stats.tessellate_seconds += t1.elapsed().as_secs_f64();
        self.stats.egui_triangles += jobs
            .iter()
            .map(|j| match &j.primitive {
                egui::epaint::Primitive::Mesh(m) => m.indices.len() as u64 / 3,
                egui::epaint::Primitive::Callback(_) => 0,
            })
            .sum::<u64>();
        let screen = egui_wgpu::ScreenDescriptor {
            size_in_pixels: [w, h],
            pixels_per_point: out.pixels_per_point,
        };
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("offscreen frame"),
            });
        let mut cmds =
            self.renderer
                .update_buffers(&self.device, &self.queue, &mut enc, &jobs, &screen);
        let view = self.color.create_view(&Default::default());
        {
            let bg = crate::app::CELL_BG.to_normalized_gamma_f32();
            let mut pass = enc
                .begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("egui and skeletons"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color {
                                r: bg[0] as f64,
                                g: bg[1] as f64,
                                b: bg[2] as f64,
                                a: 1.0,
                            }),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &self.depth,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                })
                .forget_lifetime();
            self.renderer.render(&mut pass, &jobs, &screen);
        }
        cmds.push(enc.finish());
        let index = self.queue.submit(cmds);
        for id in &out.textures_delta.free {
            self.renderer.free_texture(id);
        }
        let wait = if self.pipelined {
            self.in_flight.replace(index)
        } else {
            self.in_flight = None;
            Some(index)
        };
        if let Some(i) = wait {
            let _ = self.device.poll(wgpu::PollType::Wait {
                submission_index: Some(i),
                timeout: None,
            });
        }
        app.frame_done();
    }

    /// Waits for every frame submitted so far.
    pub fn finish(&mut self) {
        self.in_flight = None;
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
    }

    /// Reads the last frame back as RGBA rows.
    pub fn read_rgba(&self) -> Result<Vec<u8>, String> {
        let [w, h] = self.size;
        let row = (w * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: (row * h) as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.color,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buf,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([enc.finish()]);
        let slice = buf.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        rx.recv()
            .map_err(|e| e.to_string())?
            .map_err(|e| format!("cannot read the frame back: {e}"))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| format!("cannot read the frame back: {e}"))?;
        let mut out = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h as usize {
            let start = y * row as usize;
            out.extend_from_slice(&data[start..start + w as usize * 4]);
        }
        drop(data);
        buf.unmap();
        Ok(out)
    }

    pub fn write_png(&self, path: &Path) -> Result<(), String> {
        let rgba = self.read_rgba()?;
        let file = std::fs::File::create(path)
            .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), self.size[0], self.size[1]);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        // Unfiltered rows: trivially decoded by tests with zlib alone.
        enc.set_filter(png::Filter::NoFilter);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        // Opaque: egui leaves translucent alpha where it blends, which image viewers show
        // as holes; the window itself is opaque.
        let opaque: Vec<u8> = rgba
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        w.write_image_data(&opaque).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())
    }
}
