//! Each frame: the scene uploaded (instances and cameras every frame, trails only when
//! they changed), then every cell drawn in egui's render pass with its own viewport and
//! scissor. `SkeletonCallback` is what the UI hands egui to have that done.

use eframe::egui_wgpu;
use egui_wgpu::wgpu;

use super::MAX_CELLS;
use super::pipelines::Renderer3d;
use super::scene::{CellUniform, Globals, Scene};

impl Renderer3d {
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
