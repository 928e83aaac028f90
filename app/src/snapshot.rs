//! Headless rendering: a wgpu device without a window (any adapter wgpu finds,
//! software ones such as Mesa llvmpipe/lavapipe included; `WGPU_BACKEND` and
//! `WGPU_ADAPTER_NAME` respected), the same [`SceneRenderer`] as the window, and PNG
//! output. Used by `mimic-workbench --snapshot` and the snapshot tests.

use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use image::RgbaImage;
use thiserror::Error;

use crate::robot_view::LinkShape;
use crate::state::WorkbenchState;
use crate::viewport::build::{compose_frame, empty_frame};
use crate::viewport::renderer::SceneRenderer;
use crate::viewport::scene::FrameSpec;

/// Longest wait for the GPU (software rasterisers can be slow).
const WAIT: Duration = Duration::from_secs(60);

/// Errors of headless rendering.
#[derive(Debug, Error)]
pub enum SnapshotError {
    #[error("no graphics adapter found (install Mesa: llvmpipe via GL, or lavapipe via mesa-vulkan-drivers): {0}")]
    NoAdapter(String),
    #[error("cannot create the graphics device: {0}")]
    Device(String),
    #[error("GPU readback failed: {0}")]
    Readback(String),
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
}

/// A headless device with the scene renderer.
pub struct HeadlessRenderer {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter_info: wgpu::AdapterInfo,
    pub renderer: SceneRenderer,
    frame: FrameSpec,
    shapes: Vec<(usize, LinkShape)>,
}

impl HeadlessRenderer {
    /// Creates the device (prefers what `WGPU_BACKEND` / `WGPU_POWER_PREF` ask for).
    pub fn new() -> Result<HeadlessRenderer, SnapshotError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let power = wgpu::PowerPreference::from_env().unwrap_or_default();
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: power,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| SnapshotError::NoAdapter(e.to_string()))?;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("mimic headless"),
            required_features: wgpu::Features::empty(),
            required_limits:
                wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| SnapshotError::Device(e.to_string()))?;
        let renderer = SceneRenderer::new(&device, Some(&adapter), 4);
        Ok(HeadlessRenderer {
            instance,
            adapter: adapter.clone(),
            device,
            queue,
            adapter_info: adapter.get_info(),
            renderer,
            frame: empty_frame(),
            shapes: Vec::new(),
        })
    }

    /// Renders the state's 3D views at `size_px` and reads the pixels back.
    pub fn render_state(
        &mut self,
        state: &WorkbenchState,
        size_px: [u32; 2],
    ) -> Result<RgbaImage, SnapshotError> {
        compose_frame(state, size_px, &mut self.frame, &mut self.shapes);
        let cmd = self.renderer.render(&self.device, &self.queue, &self.frame);
        self.queue.submit(std::iter::once(cmd));
        self.read_back()
    }

    /// Renders the whole workbench window (panels, text, the 3D view) of `app` at
    /// `size_px` through egui's wgpu renderer, as the window would show it.
    pub fn render_app(
        &mut self,
        app: &mut crate::WorkbenchApp,
        size_px: [u32; 2],
    ) -> Result<RgbaImage, SnapshotError> {
        let mut window = self.window(size_px);
        // A few passes: egui lays out on the first and settles sizes on the next.
        for _ in 0..3 {
            window.frame(app, 0.0);
        }
        read_texture(&self.device, &self.queue, &window.target)
    }

    /// A headless "window" of `size_px`: runs frames of the app as eframe would (UI, egui
    /// tessellation, egui's wgpu paint into a target texture, submit), without presenting.
    pub fn window(&self, size_px: [u32; 2]) -> HeadlessWindow {
        let format = wgpu::TextureFormat::Rgba8Unorm;
        let egui_renderer = egui_wgpu::Renderer::new(
            &self.device,
            format,
            egui_wgpu::RendererOptions::PREDICTABLE,
        );
        let render_state = egui_wgpu::RenderState {
            adapter: self.adapter.clone(),
            available_adapters: vec![self.adapter.clone()],
            instance: self.instance.clone(),
            device: self.device.clone(),
            queue: self.queue.clone(),
            target_format: format,
            renderer: std::sync::Arc::new(egui::mutex::RwLock::new(egui_renderer)),
        };
        let ctx = egui::Context::default();
        crate::theme::apply(&ctx);
        let target = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("mimic ui snapshot"),
            size: wgpu::Extent3d {
                width: size_px[0],
                height: size_px[1],
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = target.create_view(&Default::default());
        HeadlessWindow {
            ctx,
            render_state,
            target,
            view,
            size_px,
            time_s: 0.0,
            last_split_ms: [0.0; 3],
        }
    }

    /// Waits until the GPU (or the software rasteriser) has finished all submitted work.
    pub fn wait_idle(&self) -> Result<(), SnapshotError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(WAIT),
            })
            .map(|_| ())
            .map_err(|e| SnapshotError::Readback(e.to_string()))
    }

    /// Copies the renderer's colour texture into an image.
    pub fn read_back(&self) -> Result<RgbaImage, SnapshotError> {
        let tex = self
            .renderer
            .color_texture()
            .ok_or_else(|| SnapshotError::Readback("nothing rendered".into()))?;
        read_texture(&self.device, &self.queue, tex)
    }
}

/// A window without a window system: see [`HeadlessRenderer::window`].
pub struct HeadlessWindow {
    pub ctx: egui::Context,
    pub render_state: egui_wgpu::RenderState,
    pub target: wgpu::Texture,
    view: wgpu::TextureView,
    size_px: [u32; 2],
    time_s: f64,
    /// Wall time of the last frame's parts: run_ui (the app), tessellate, egui paint
    /// (upload + encode + submit), ms.
    pub last_split_ms: [f64; 3],
}

impl HeadlessWindow {
    /// One frame `dt_s` after the previous: the app's UI, tessellation, egui's paint of
    /// the window, submit (no wait for the GPU).
    pub fn frame(&mut self, app: &mut crate::WorkbenchApp, dt_s: f64) {
        self.time_s += dt_s;
        let screen = egui::Rect::from_min_size(
            egui::Pos2::ZERO,
            egui::vec2(self.size_px[0] as f32, self.size_px[1] as f32),
        );
        let input = egui::RawInput {
            screen_rect: Some(screen),
            time: Some(self.time_s),
            predicted_dt: dt_s as f32,
            ..Default::default()
        };
        let rs = self.render_state.clone();
        let t0 = std::time::Instant::now();
        let no3d = std::env::var("MIMIC_PROF_NO3D").is_ok();
        let mut out = self.ctx.run_ui(input, |ui| {
            app.workbench_ui(ui, if no3d { None } else { Some(&rs) })
        });
        let device = &self.render_state.device;
        let queue = &self.render_state.queue;
        let mut renderer = self.render_state.renderer.write();
        for (id, deltas) in out.textures_delta.set.drain() {
            for delta in &deltas {
                renderer.update_texture(device, queue, id, delta);
            }
        }
        let t1 = std::time::Instant::now();
        let jobs = self.ctx.tessellate(std::mem::take(&mut out.shapes), 1.0);
        let t2 = std::time::Instant::now();
        let screen_desc = egui_wgpu::ScreenDescriptor {
            size_in_pixels: self.size_px,
            pixels_per_point: 1.0,
        };
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("mimic ui"),
        });
        let extra = renderer.update_buffers(device, queue, &mut enc, &jobs, &screen_desc);
        {
            let mut pass = enc
                .begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("mimic ui"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &self.view,
                        resolve_target: None,
                        depth_slice: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    ..Default::default()
                })
                .forget_lifetime();
            renderer.render(&mut pass, &jobs, &screen_desc);
        }
        queue.submit(extra.into_iter().chain(std::iter::once(enc.finish())));
        let t3 = std::time::Instant::now();
        let ms =
            |a: std::time::Instant, b: std::time::Instant| b.duration_since(a).as_secs_f64() * 1e3;
        self.last_split_ms = [ms(t0, t1), ms(t1, t2), ms(t2, t3)];
        for id in out.textures_delta.free.drain() {
            renderer.free_texture(&id);
        }
    }
}

/// Copies an `Rgba8Unorm` texture (with `COPY_SRC`) into an image.
pub fn read_texture(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    tex: &wgpu::Texture,
) -> Result<RgbaImage, SnapshotError> {
    {
        let (w, h) = (tex.width(), tex.height());
        let unpadded = w * 4;
        let padded = unpadded.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("mimic readback"),
            size: u64::from(padded) * u64::from(h),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("mimic readback"),
        });
        enc.copy_texture_to_buffer(
            tex.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded),
                    rows_per_image: None,
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        let index = queue.submit(std::iter::once(enc.finish()));
        let (tx, rx) = mpsc::channel();
        buffer
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |r| drop(tx.send(r)));
        device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(index),
                timeout: Some(WAIT),
            })
            .map_err(|e| SnapshotError::Readback(e.to_string()))?;
        rx.recv_timeout(WAIT)
            .map_err(|e| SnapshotError::Readback(e.to_string()))?
            .map_err(|e| SnapshotError::Readback(e.to_string()))?;
        let data = buffer
            .slice(..)
            .get_mapped_range()
            .map_err(|e| SnapshotError::Readback(e.to_string()))?;
        let mut pixels = Vec::with_capacity((unpadded * h) as usize);
        for row in data.chunks_exact(padded as usize) {
            pixels.extend_from_slice(row.get(..unpadded as usize).unwrap_or(row));
        }
        drop(data);
        buffer.unmap();
        RgbaImage::from_raw(w, h, pixels)
            .ok_or_else(|| SnapshotError::Readback("pixel buffer has the wrong size".into()))
    }
}

/// Writes an image as PNG.
pub fn save_png(image: &RgbaImage, path: &Path) -> Result<(), SnapshotError> {
    image.save(path).map_err(|e| SnapshotError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}
