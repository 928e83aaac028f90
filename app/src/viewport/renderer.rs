//! The wgpu scene renderer of the 3D views. It draws a [`FrameSpec`] into its own
//! colour + depth textures (egui's render pass has no depth), multisampled when the
//! adapter allows, and resolves into a single-sample `Rgba8Unorm` texture that the app
//! registers with egui and the headless snapshot copies to a PNG.
//!
//! Per view: one draw for the ground, one instanced draw each for bones, spheres and
//! boxes, one draw for the blended overlays — five draw calls whatever the body count.
//! Blending is on only where something can be translucent (bones and spheres: the HMM
//! ghost and GMR path; the overlays): on software rasterisers the read-modify-write of
//! blending the full-screen ground costs more than shading it.
//! Colour values written are sRGB-encoded (see `shaders/common.wgsl`).

use wgpu::util::DeviceExt;

use super::gpu::{
    BoneInstance, BoxInstance, FlatVertex, Globals, MeshVertex, SphereInstance, BONE_ATTRIBUTES,
    BOX_ATTRIBUTES, FLAT_ATTRIBUTES, MAX_BLOBS, MESH_VERTEX_ATTRIBUTES, SPHERE_ATTRIBUTES,
};
use super::mesh::{self, MeshData};
use super::scene::{FrameSpec, SceneStyle, ViewSpec};

/// Format of the resolved colour texture.
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Format of the depth buffer.
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Most views one frame can hold.
pub const MAX_VIEWS: usize = 4;

/// `shaders/common.wgsl`.
pub const COMMON_WGSL: &str = include_str!("../../../shaders/common.wgsl");
/// `shaders/mesh.wgsl` with the common prelude.
pub const MESH_WGSL: &str = concat!(
    include_str!("../../../shaders/common.wgsl"),
    include_str!("../../../shaders/mesh.wgsl")
);
/// `shaders/ground.wgsl` with the common prelude.
pub const GROUND_WGSL: &str = concat!(
    include_str!("../../../shaders/common.wgsl"),
    include_str!("../../../shaders/ground.wgsl")
);
/// `shaders/flat.wgsl` with the common prelude.
pub const FLAT_WGSL: &str = concat!(
    include_str!("../../../shaders/common.wgsl"),
    include_str!("../../../shaders/flat.wgsl")
);

/// Every shader the renderer builds, by name (for validation tests).
pub const ALL_SHADERS: [(&str, &str); 3] = [
    ("mesh.wgsl", MESH_WGSL),
    ("ground.wgsl", GROUND_WGSL),
    ("flat.wgsl", FLAT_WGSL),
];

struct GpuMesh {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
}

impl GpuMesh {
    fn new(device: &wgpu::Device, label: &str, data: &MeshData) -> GpuMesh {
        GpuMesh {
            vertices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(&data.vertices),
                usage: wgpu::BufferUsages::VERTEX,
            }),
            indices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(&data.indices),
                usage: wgpu::BufferUsages::INDEX,
            }),
            index_count: data.indices.len() as u32,
        }
    }
}

/// A vertex buffer that grows (doubling) to fit what is written.
struct GrowBuffer {
    label: &'static str,
    buffer: wgpu::Buffer,
    capacity_bytes: u64,
}

impl GrowBuffer {
    fn new(device: &wgpu::Device, label: &'static str) -> GrowBuffer {
        let capacity_bytes = 4096;
        GrowBuffer {
            label,
            buffer: Self::create(device, label, capacity_bytes),
            capacity_bytes,
        }
    }

    fn create(device: &wgpu::Device, label: &str, size: u64) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn write(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, bytes: &[u8]) {
        let need = bytes.len() as u64;
        if need > self.capacity_bytes {
            self.capacity_bytes = need.next_power_of_two();
            self.buffer = Self::create(device, self.label, self.capacity_bytes);
        }
        if !bytes.is_empty() {
            queue.write_buffer(&self.buffer, 0, bytes);
        }
    }
}

struct Target {
    size_px: [u32; 2],
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    msaa_view: Option<wgpu::TextureView>,
    depth_view: wgpu::TextureView,
}

/// Ranges of one view in the shared instance buffers.
#[derive(Copy, Clone, Default)]
struct ViewRanges {
    bones: (u32, u32),
    spheres: (u32, u32),
    boxes: (u32, u32),
    flat: (u32, u32),
}

/// Scene renderer; see the module docs.
pub struct SceneRenderer {
    sample_count: u32,
    globals: Vec<(wgpu::Buffer, wgpu::BindGroup)>,
    bone_pipeline: wgpu::RenderPipeline,
    sphere_pipeline: wgpu::RenderPipeline,
    box_pipeline: wgpu::RenderPipeline,
    ground_pipeline: wgpu::RenderPipeline,
    flat_pipeline: wgpu::RenderPipeline,
    cylinder: GpuMesh,
    sphere: GpuMesh,
    cube: GpuMesh,
    bone_buf: GrowBuffer,
    sphere_buf: GrowBuffer,
    box_buf: GrowBuffer,
    flat_buf: GrowBuffer,
    target: Option<Target>,
    // Scratch, reused every frame.
    bones: Vec<BoneInstance>,
    spheres: Vec<SphereInstance>,
    boxes: Vec<BoxInstance>,
    flat: Vec<FlatVertex>,
    ranges: Vec<ViewRanges>,
}

fn range(start: usize, end: usize) -> (u32, u32) {
    (start as u32, end as u32)
}

/// The MSAA sample count to use: `requested` when the adapter can multisample the colour and
/// depth formats with it, else 1 (without an adapter to ask: `requested` within 1..=4).
fn supported_sample_count(adapter: Option<&wgpu::Adapter>, requested: u32) -> u32 {
    let sample_count = requested;
    match adapter {
        Some(a) if sample_count > 1 => {
            let c = a.get_texture_format_features(COLOR_FORMAT);
            let d = a.get_texture_format_features(DEPTH_FORMAT);
            if c.flags.sample_count_supported(sample_count)
                && d.flags.sample_count_supported(sample_count)
            {
                sample_count
            } else {
                1
            }
        }
        Some(_) => 1,
        None => sample_count.clamp(1, 4),
    }
}

/// The globals' bind group layout, and a uniform buffer with its bind group per view.
fn globals_bindings(
    device: &wgpu::Device,
) -> (wgpu::BindGroupLayout, Vec<(wgpu::Buffer, wgpu::BindGroup)>) {
    let globals_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("mimic globals"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<Globals>() as u64),
            },
            count: None,
        }],
    });
    let globals = (0..MAX_VIEWS)
        .map(|_| {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("mimic globals"),
                size: std::mem::size_of::<Globals>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("mimic globals"),
                layout: &globals_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: buffer.as_entire_binding(),
                }],
            });
            (buffer, group)
        })
        .collect();
    (globals_layout, globals)
}

/// One render pipeline of the scene.
struct PipelineSpec<'a> {
    label: &'a str,
    module: &'a wgpu::ShaderModule,
    vs: &'a str,
    fs: &'a str,
    buffers: &'a [Option<wgpu::VertexBufferLayout<'a>>],
    cull: Option<wgpu::Face>,
    depth_write: bool,
    blend: Option<wgpu::BlendState>,
    depth_compare: wgpu::CompareFunction,
}

/// A triangle-list pipeline of the scene onto `COLOR_FORMAT` and `DEPTH_FORMAT`.
fn scene_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    sample_count: u32,
    spec: &PipelineSpec<'_>,
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(spec.label),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module: spec.module,
            entry_point: Some(spec.vs),
            compilation_options: Default::default(),
            buffers: spec.buffers,
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: spec.cull,
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(spec.depth_write),
            depth_compare: Some(spec.depth_compare),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: wgpu::MultisampleState {
            count: sample_count,
            ..Default::default()
        },
        fragment: Some(wgpu::FragmentState {
            module: spec.module,
            entry_point: Some(spec.fs),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: COLOR_FORMAT,
                blend: spec.blend,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}

/// The uniforms of one view: camera, light, ground grid, fog and the shadow blobs.
fn view_globals(view: &ViewSpec, style: &SceneStyle) -> Globals {
    let s = &view.scene;
    let [_, _, w, h] = view.rect_px;
    let cam = &view.camera;
    let eye = cam.eye_in_world();
    let mut blobs = [[0.0f32; 4]; MAX_BLOBS];
    for (dst, src) in blobs.iter_mut().zip(&s.blobs) {
        *dst = *src;
    }
    let light = glam::Vec3::new(0.35, 0.55, 0.9).normalize();
    Globals {
        view_proj: cam
            .clip_from_world(w.max(1) as f32 / h.max(1) as f32)
            .to_cols_array_2d(),
        eye: [eye.x, eye.y, eye.z, 0.0],
        light: [light.x, light.y, light.z, 0.35],
        ground: [
            s.ground_centre[0],
            s.ground_centre[1],
            (cam.distance_m * 3.0).clamp(4.0, 40.0),
            style.grid_cell_m,
        ],
        ground_color: [
            style.ground[0],
            style.ground[1],
            style.ground[2],
            style.grid_strength,
        ],
        fog: [
            style.background[0],
            style.background[1],
            style.background[2],
            (cam.distance_m * 2.0).max(3.0),
        ],
        counts: [s.blobs.len().min(MAX_BLOBS) as u32, 0, 0, 0],
        blobs,
    }
}

impl SceneRenderer {
    /// Builds pipelines and meshes. `sample_count` is the MSAA sample count to try (4 or
    /// 1); it falls back to 1 when the adapter cannot multisample the formats.
    pub fn new(device: &wgpu::Device, adapter: Option<&wgpu::Adapter>, sample_count: u32) -> Self {
        let sample_count = supported_sample_count(adapter, sample_count);
        let (globals_layout, globals) = globals_bindings(device);
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("mimic scene"),
            bind_group_layouts: &[Some(&globals_layout)],
            immediate_size: 0,
        });
        let module = |label: &str, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            })
        };
        let mesh_module = module("mesh.wgsl", MESH_WGSL);
        let ground_module = module("ground.wgsl", GROUND_WGSL);
        let flat_module = module("flat.wgsl", FLAT_WGSL);

        let mesh_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<MeshVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &MESH_VERTEX_ATTRIBUTES,
        };
        let instance_layout = |stride: usize, attributes| wgpu::VertexBufferLayout {
            array_stride: stride as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes,
        };
        let back = Some(wgpu::Face::Back);
        let bone_pipeline = scene_pipeline(
            device,
            &layout,
            sample_count,
            &PipelineSpec {
                label: "mimic bones",
                module: &mesh_module,
                vs: "vs_bone",
                fs: "fs_mesh",
                buffers: &[
                    Some(mesh_layout.clone()),
                    Some(instance_layout(
                        std::mem::size_of::<BoneInstance>(),
                        &BONE_ATTRIBUTES,
                    )),
                ],
                cull: back,
                depth_write: true,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                depth_compare: wgpu::CompareFunction::LessEqual,
            },
        );
        let sphere_pipeline = scene_pipeline(
            device,
            &layout,
            sample_count,
            &PipelineSpec {
                label: "mimic spheres",
                module: &mesh_module,
                vs: "vs_sphere",
                fs: "fs_mesh",
                buffers: &[
                    Some(mesh_layout.clone()),
                    Some(instance_layout(
                        std::mem::size_of::<SphereInstance>(),
                        &SPHERE_ATTRIBUTES,
                    )),
                ],
                cull: back,
                depth_write: true,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                depth_compare: wgpu::CompareFunction::LessEqual,
            },
        );
        let box_pipeline = scene_pipeline(
            device,
            &layout,
            sample_count,
            &PipelineSpec {
                label: "mimic boxes",
                module: &mesh_module,
                vs: "vs_box",
                fs: "fs_mesh",
                buffers: &[
                    Some(mesh_layout),
                    Some(instance_layout(
                        std::mem::size_of::<BoxInstance>(),
                        &BOX_ATTRIBUTES,
                    )),
                ],
                cull: back,
                depth_write: true,
                blend: None,
                depth_compare: wgpu::CompareFunction::LessEqual,
            },
        );
        let ground_pipeline = scene_pipeline(
            device,
            &layout,
            sample_count,
            &PipelineSpec {
                label: "mimic ground",
                module: &ground_module,
                vs: "vs_ground",
                fs: "fs_ground",
                buffers: &[],
                cull: None,
                depth_write: true,
                blend: None,
                depth_compare: wgpu::CompareFunction::LessEqual,
            },
        );
        let flat_pipeline = scene_pipeline(
            device,
            &layout,
            sample_count,
            &PipelineSpec {
                label: "mimic overlays",
                module: &flat_module,
                vs: "vs_flat",
                fs: "fs_flat",
                buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<FlatVertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &FLAT_ATTRIBUTES,
            })],
                cull: None,
                depth_write: false,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                depth_compare: // The ground overlays (support polygons, ZMP and CoM traces) show through the
            // bodies standing on them: the robot would hide its own ZMP.
            wgpu::CompareFunction::Always,
            },
        );
        SceneRenderer {
            sample_count,
            globals,
            bone_pipeline,
            sphere_pipeline,
            box_pipeline,
            ground_pipeline,
            flat_pipeline,
            cylinder: GpuMesh::new(device, "cylinder", &mesh::cylinder(16)),
            sphere: GpuMesh::new(device, "sphere", &mesh::sphere(12, 8)),
            cube: GpuMesh::new(device, "cube", &mesh::cube()),
            bone_buf: GrowBuffer::new(device, "bone instances"),
            sphere_buf: GrowBuffer::new(device, "sphere instances"),
            box_buf: GrowBuffer::new(device, "box instances"),
            flat_buf: GrowBuffer::new(device, "overlay vertices"),
            target: None,
            bones: Vec::new(),
            spheres: Vec::new(),
            boxes: Vec::new(),
            flat: Vec::new(),
            ranges: Vec::new(),
        }
    }

    /// MSAA samples in use.
    pub fn sample_count(&self) -> u32 {
        self.sample_count
    }

    /// The resolved colour texture of the last frame (`COLOR_FORMAT`).
    pub fn color_texture(&self) -> Option<&wgpu::Texture> {
        self.target.as_ref().map(|t| &t.color)
    }

    /// A view of [`Self::color_texture`].
    pub fn color_view(&self) -> Option<&wgpu::TextureView> {
        self.target.as_ref().map(|t| &t.color_view)
    }

    /// Makes sure the targets have `size_px`; returns true when they were (re)created
    /// (the app then re-registers the texture with egui).
    pub fn ensure_target(&mut self, device: &wgpu::Device, size_px: [u32; 2]) -> bool {
        let size_px = [size_px[0].clamp(1, 8192), size_px[1].clamp(1, 8192)];
        if self.target.as_ref().is_some_and(|t| t.size_px == size_px) {
            return false;
        }
        let extent = wgpu::Extent3d {
            width: size_px[0],
            height: size_px[1],
            depth_or_array_layers: 1,
        };
        let tex = |label: &str, format, samples, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: extent,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let color = tex(
            "mimic scene colour",
            COLOR_FORMAT,
            1,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
        );
        let msaa_view = (self.sample_count > 1).then(|| {
            tex(
                "mimic scene msaa",
                COLOR_FORMAT,
                self.sample_count,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
            )
            .create_view(&Default::default())
        });
        let depth_view = tex(
            "mimic scene depth",
            DEPTH_FORMAT,
            self.sample_count,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        )
        .create_view(&Default::default());
        let color_view = color.create_view(&Default::default());
        self.target = Some(Target {
            size_px,
            color,
            color_view,
            msaa_view,
            depth_view,
        });
        true
    }

    /// Encodes the frame; the caller submits the returned command buffer. Views past
    /// [`MAX_VIEWS`] are ignored.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        frame: &FrameSpec,
    ) -> wgpu::CommandBuffer {
        self.ensure_target(device, frame.size_px);
        self.bones.clear();
        self.spheres.clear();
        self.boxes.clear();
        self.flat.clear();
        self.ranges.clear();
        for (i, view) in frame.views.iter().take(MAX_VIEWS).enumerate() {
            let s = &view.scene;
            let mut r = ViewRanges::default();
            let b0 = self.bones.len();
            self.bones.extend_from_slice(&s.bones);
            r.bones = range(b0, self.bones.len());
            let s0 = self.spheres.len();
            self.spheres.extend_from_slice(&s.spheres);
            r.spheres = range(s0, self.spheres.len());
            let x0 = self.boxes.len();
            self.boxes.extend_from_slice(&s.boxes);
            r.boxes = range(x0, self.boxes.len());
            let f0 = self.flat.len();
            self.flat.extend_from_slice(&s.flat);
            r.flat = range(f0, self.flat.len());
            self.ranges.push(r);

            let globals = view_globals(view, &frame.style);
            if let Some((buf, _)) = self.globals.get(i) {
                queue.write_buffer(buf, 0, bytemuck::bytes_of(&globals));
            }
        }
        self.bone_buf
            .write(device, queue, bytemuck::cast_slice(&self.bones));
        self.sphere_buf
            .write(device, queue, bytemuck::cast_slice(&self.spheres));
        self.box_buf
            .write(device, queue, bytemuck::cast_slice(&self.boxes));
        self.flat_buf
            .write(device, queue, bytemuck::cast_slice(&self.flat));

        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("mimic scene"),
        });
        if let Some(target) = self.target.as_ref() {
            let bg = frame.style.background;
            let srgb = |x: f32| {
                if x <= 0.003_130_8 {
                    f64::from(x * 12.92)
                } else {
                    f64::from(1.055 * x.powf(1.0 / 2.4) - 0.055)
                }
            };
            let (color_view, resolve) = match target.msaa_view.as_ref() {
                Some(m) => (m, Some(&target.color_view)),
                None => (&target.color_view, None),
            };
            let [tw, th] = target.size_px;
            // One render pass per view (the first clears): each view's state starts
            // fresh, which the GL backend needs for several viewports in one target.
            for (k, ((view, r), (_, group))) in frame
                .views
                .iter()
                .zip(&self.ranges)
                .zip(&self.globals)
                .enumerate()
            {
                let load = if k == 0 {
                    wgpu::LoadOp::Clear(wgpu::Color {
                        r: srgb(bg[0]),
                        g: srgb(bg[1]),
                        b: srgb(bg[2]),
                        a: 1.0,
                    })
                } else {
                    wgpu::LoadOp::Load
                };
                let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("mimic scene view"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: color_view,
                        resolve_target: resolve,
                        depth_slice: None,
                        ops: wgpu::Operations {
                            load,
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &target.depth_view,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    ..Default::default()
                });
                let [x, y, w, h] = view.rect_px;
                let x = x.min(tw - 1);
                let y = y.min(th - 1);
                let w = w.clamp(1, tw - x);
                let h = h.clamp(1, th - y);
                pass.set_viewport(x as f32, y as f32, w as f32, h as f32, 0.0, 1.0);
                pass.set_scissor_rect(x, y, w, h);
                pass.set_bind_group(0, group, &[]);

                pass.set_pipeline(&self.ground_pipeline);
                pass.draw(0..6, 0..1);

                for (pipeline, mesh, buf, (a, b)) in [
                    (&self.bone_pipeline, &self.cylinder, &self.bone_buf, r.bones),
                    (
                        &self.sphere_pipeline,
                        &self.sphere,
                        &self.sphere_buf,
                        r.spheres,
                    ),
                    (&self.box_pipeline, &self.cube, &self.box_buf, r.boxes),
                ] {
                    if b > a {
                        pass.set_pipeline(pipeline);
                        pass.set_vertex_buffer(0, mesh.vertices.slice(..));
                        pass.set_vertex_buffer(1, buf.buffer.slice(..));
                        pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint16);
                        pass.draw_indexed(0..mesh.index_count, 0, a..b);
                    }
                }
                let (a, b) = r.flat;
                if b > a {
                    pass.set_pipeline(&self.flat_pipeline);
                    pass.set_vertex_buffer(0, self.flat_buf.buffer.slice(..));
                    pass.draw(a..b, 0..1);
                }
            }
        }
        encoder.finish()
    }
}
