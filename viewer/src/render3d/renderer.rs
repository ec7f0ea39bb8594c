//! The wgpu pipelines that draw a [`Scene3d`]: shared by the offscreen renderer (snapshots)
//! and the GUI's 3D view.

use super::camera::VirtualCamera;
use super::scene::{Scene3d, vertex_bytes};

/// Colour format the scene is drawn in (bytes straight from the scene's colours).
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Depth format of the scene's depth buffer.
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Background of the 3D view.
pub const BACKGROUND: [u8; 3] = [28, 30, 34];

const SHADER: &str = include_str!("scene.wgsl");
const UNIFORM_BYTES: u64 = 80;
/// Point vertex: position, colour, corner offset in pixels.
const POINT_VERTEX_BYTES: usize = 24;
/// Points a [`SceneRenderer::draw_preview`] draws at most: every k-th point of each batch, k
/// as small as keeps the total under this. On lavapipe 100 k points cost about 35 ms a draw
/// (`cargo bench --profile dev -p geomvla-viewer --bench render3d`); the GUI's 3D view draws
/// the preview while its camera moves and everything once it rests.
pub const POINT_BUDGET: usize = 25_000;

/// A vertex buffer that grows as needed.
struct GrowBuffer {
    buffer: Option<wgpu::Buffer>,
    count: u32,
    label: &'static str,
}

impl GrowBuffer {
    fn new(label: &'static str) -> Self {
        Self {
            buffer: None,
            count: 0,
            label,
        }
    }

    fn upload(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, bytes: &[u8], count: usize) {
        self.count = count as u32;
        if bytes.is_empty() {
            return;
        }
        let fits = self
            .buffer
            .as_ref()
            .is_some_and(|b| b.size() >= bytes.len() as u64);
        if !fits {
            self.buffer = Some(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(self.label),
                size: (bytes.len() as u64).next_power_of_two(),
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        queue.write_buffer(self.buffer.as_ref().expect("created above"), 0, bytes);
    }

    fn slice(&self) -> Option<wgpu::BufferSlice<'_>> {
        match (&self.buffer, self.count) {
            (Some(b), n) if n > 0 => Some(b.slice(..)),
            _ => None,
        }
    }
}

/// The scene's pipelines and its uploaded geometry.
pub struct SceneRenderer {
    triangles: wgpu::RenderPipeline,
    lines: wgpu::RenderPipeline,
    points: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    triangle_vertices: GrowBuffer,
    line_vertices: GrowBuffer,
    point_vertices: GrowBuffer,
    /// Every k-th point of each batch (see [`POINT_BUDGET`]); empty when k is 1.
    point_preview: GrowBuffer,
}

fn vertex_attributes(first_location: u32) -> [wgpu::VertexAttribute; 2] {
    [
        wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Float32x3,
            offset: 0,
            shader_location: first_location,
        },
        wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Unorm8x4,
            offset: 12,
            shader_location: first_location + 1,
        },
    ]
}

impl SceneRenderer {
    /// Builds the pipelines for a [`COLOR_FORMAT`] target with a [`DEPTH_FORMAT`] depth buffer.
    pub fn new(device: &wgpu::Device) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render3d scene"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bind_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render3d uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: wgpu::BufferSize::new(UNIFORM_BYTES),
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render3d"),
            bind_group_layouts: &[Some(&bind_layout)],
            immediate_size: 0,
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render3d uniforms"),
            size: UNIFORM_BYTES,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render3d uniforms"),
            layout: &bind_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniforms.as_entire_binding(),
            }],
        });
        let mesh_attrs = vertex_attributes(0);
        let mesh_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: 16,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &mesh_attrs,
        })];
        let [a, b] = vertex_attributes(0);
        let point_attrs = [
            a,
            b,
            wgpu::VertexAttribute {
                format: wgpu::VertexFormat::Float32x2,
                offset: 16,
                shader_location: 2,
            },
        ];
        // Six vertices per point rather than one instance per point: on llvmpipe a 100 k-point
        // frame took 77 instead of 89 ms (render3d bench).
        let point_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: POINT_VERTEX_BYTES as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &point_attrs,
        })];
        let pipeline = |label, entry, buffers: &[Option<wgpu::VertexBufferLayout>], topology| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState {
                    topology,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::LessEqual),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_color"),
                    compilation_options: Default::default(),
                    targets: &[Some(COLOR_FORMAT.into())],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        Self {
            triangles: pipeline(
                "render3d triangles",
                "vs_mesh",
                &mesh_buffers,
                wgpu::PrimitiveTopology::TriangleList,
            ),
            lines: pipeline(
                "render3d lines",
                "vs_mesh",
                &mesh_buffers,
                wgpu::PrimitiveTopology::LineList,
            ),
            points: pipeline(
                "render3d points",
                "vs_point",
                &point_buffers,
                wgpu::PrimitiveTopology::TriangleList,
            ),
            uniforms,
            bind_group,
            triangle_vertices: GrowBuffer::new("render3d triangles"),
            line_vertices: GrowBuffer::new("render3d lines"),
            point_vertices: GrowBuffer::new("render3d points"),
            point_preview: GrowBuffer::new("render3d point preview"),
        }
    }

    /// Uploads `scene` and the camera for an image of `width × height` pixels.
    pub fn prepare(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        scene: &Scene3d,
        camera: &VirtualCamera,
        width: u32,
        height: u32,
    ) {
        self.set_camera(queue, camera, width, height);
        self.upload(device, queue, scene);
    }

    /// Uploads the camera for an image of `width × height` pixels.
    pub fn set_camera(&self, queue: &wgpu::Queue, camera: &VirtualCamera, width: u32, height: u32) {
        let vp = camera.view_proj(width, height);
        let mut u = Vec::with_capacity(UNIFORM_BYTES as usize);
        // Column-major, as WGSL's mat4x4 expects (nalgebra stores columns contiguously).
        for c in vp.as_slice() {
            u.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        for c in [width as f32, height as f32, 0.0, 0.0] {
            u.extend_from_slice(&c.to_le_bytes());
        }
        queue.write_buffer(&self.uniforms, 0, &u);
    }

    /// Uploads the scene's geometry.
    pub fn upload(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, scene: &Scene3d) {
        let tri = &scene.triangles;
        self.triangle_vertices
            .upload(device, queue, &vertex_bytes(tri), tri.len());
        let lines = &scene.lines;
        self.line_vertices
            .upload(device, queue, &vertex_bytes(lines), lines.len());
        let count: usize = scene.points.iter().map(|b| b.points.len()).sum();
        let stride = count.div_ceil(POINT_BUDGET).max(1);
        let mut bytes = Vec::with_capacity(count * 6 * POINT_VERTEX_BYTES);
        let mut preview = Vec::new();
        let mut preview_count = 0;
        for batch in &scene.points {
            let h = batch.size_px / 2.0;
            let corners = [[-h, -h], [h, -h], [h, h], [-h, -h], [h, h], [-h, h]];
            for (i, p) in batch.points.iter().enumerate() {
                let start = bytes.len();
                for c in corners {
                    p.write_to(&mut bytes);
                    bytes.extend_from_slice(&c[0].to_le_bytes());
                    bytes.extend_from_slice(&c[1].to_le_bytes());
                }
                if stride > 1 && i % stride == 0 {
                    preview.extend_from_slice(&bytes[start..]);
                    preview_count += 1;
                }
            }
        }
        self.point_vertices.upload(device, queue, &bytes, count * 6);
        self.point_preview
            .upload(device, queue, &preview, preview_count * 6);
    }

    /// Whether [`SceneRenderer::draw_preview`] draws fewer points than
    /// [`SceneRenderer::draw`] (the uploaded scene has more than [`POINT_BUDGET`]).
    pub fn has_preview(&self) -> bool {
        self.point_preview.count > 0
    }

    /// Draws what [`SceneRenderer::upload`] uploaded: triangles, then lines, then points.
    pub fn draw(&self, pass: &mut wgpu::RenderPass<'_>) {
        self.draw_with_points(pass, &self.point_vertices);
    }

    /// [`SceneRenderer::draw`] with at most about [`POINT_BUDGET`] points (all of them when
    /// the scene has no more); triangles and lines in full.
    pub fn draw_preview(&self, pass: &mut wgpu::RenderPass<'_>) {
        let points = if self.has_preview() {
            &self.point_preview
        } else {
            &self.point_vertices
        };
        self.draw_with_points(pass, points);
    }

    fn draw_with_points(&self, pass: &mut wgpu::RenderPass<'_>, points: &GrowBuffer) {
        pass.set_bind_group(0, &self.bind_group, &[]);
        if let Some(s) = self.triangle_vertices.slice() {
            pass.set_pipeline(&self.triangles);
            pass.set_vertex_buffer(0, s);
            pass.draw(0..self.triangle_vertices.count, 0..1);
        }
        if let Some(s) = self.line_vertices.slice() {
            pass.set_pipeline(&self.lines);
            pass.set_vertex_buffer(0, s);
            pass.draw(0..self.line_vertices.count, 0..1);
        }
        if let Some(s) = points.slice() {
            pass.set_pipeline(&self.points);
            pass.set_vertex_buffer(0, s);
            pass.draw(0..points.count, 0..1);
        }
    }
}
