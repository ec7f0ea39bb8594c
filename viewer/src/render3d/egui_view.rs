//! The 3D view inside egui: the scene is drawn into an offscreen target in the paint
//! callback's `prepare` (same pipelines and depth buffer as snapshots), then blitted into
//! egui's render pass over the widget's rectangle.

use super::camera::OrbitCamera;
use super::renderer::SceneRenderer;
use super::scene::Scene3d;
use super::target::RenderTarget;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// What the 3D view keeps on the GPU, stored in egui-wgpu's callback resources.
pub struct View3dResources {
    renderer: SceneRenderer,
    target: RenderTarget,
    blit: wgpu::RenderPipeline,
    blit_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    blit_group: wgpu::BindGroup,
    uploaded_scene: Option<u64>,
    /// What the target holds now: a frame asking for the same is blitted without drawing.
    drawn: Option<DrawKey>,
    /// Whether that image has only the point budget's points (drawn while the camera moved).
    drawn_preview: bool,
    /// Scene draws so far (the [`draws`] counter), and how many of them were previews.
    draws: u64,
    preview_draws: u64,
}

/// Everything a drawn image depends on: the scene version, the camera and the size.
#[derive(Clone, Copy, Debug, PartialEq)]
struct DrawKey {
    scene_id: u64,
    camera: OrbitCamera,
    size: [u32; 2],
}

/// How many times the 3D view has drawn its scene in `render_state` since [`install`]: a frame
/// whose scene, camera and size are the previous frame's reuses the last image instead.
pub fn draws(render_state: &egui_wgpu::RenderState) -> u64 {
    counter(render_state, |r| r.draws)
}

/// How many of the [`draws`] drew only the point budget's points
/// ([`super::renderer::POINT_BUDGET`]): a frame whose camera moved since the last draw, over a
/// scene with more points than the budget. The first frame with the camera at rest again
/// draws every point.
pub fn preview_draws(render_state: &egui_wgpu::RenderState) -> u64 {
    counter(render_state, |r| r.preview_draws)
}

/// One of the 3D view's counters in `render_state` (0 before [`install`]).
fn counter(render_state: &egui_wgpu::RenderState, read: fn(&View3dResources) -> u64) -> u64 {
    render_state
        .renderer
        .read()
        .callback_resources
        .get::<View3dResources>()
        .map_or(0, read)
}

/// A new scene version, unique in the process, so two panels' scenes never share one.
fn next_scene_id() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Makes the 3D view available in an egui app rendered by `render_state` (eframe's
/// `CreationContext::wgpu_render_state`, or egui_kittest's renderer). `msaa_samples` must be
/// egui's (1 unless the app asked for multisampling).
pub fn install(render_state: &egui_wgpu::RenderState, msaa_samples: u32) {
    let device = &render_state.device;
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("render3d blit"),
        source: wgpu::ShaderSource::Wgsl(include_str!("scene.wgsl").into()),
    });
    let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("render3d blit"),
        entries: &[
            wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Float { filterable: true },
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 1,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                count: None,
            },
        ],
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("render3d blit"),
        bind_group_layouts: &[Some(&blit_layout)],
        immediate_size: 0,
    });
    let blit = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("render3d blit"),
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module: &module,
            entry_point: Some("vs_blit"),
            compilation_options: Default::default(),
            buffers: &[],
        },
        primitive: Default::default(),
        depth_stencil: None,
        multisample: wgpu::MultisampleState {
            count: msaa_samples.max(1),
            ..Default::default()
        },
        fragment: Some(wgpu::FragmentState {
            module: &module,
            entry_point: Some("fs_blit"),
            compilation_options: Default::default(),
            targets: &[Some(render_state.target_format.into())],
        }),
        multiview_mask: None,
        cache: None,
    });
    let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some("render3d blit"),
        ..Default::default()
    });
    let target = RenderTarget::new(device, 1, 1);
    let blit_group = blit_group(device, &blit_layout, &target, &sampler);
    render_state
        .renderer
        .write()
        .callback_resources
        .insert(View3dResources {
            renderer: SceneRenderer::new(device),
            target,
            blit,
            blit_layout,
            sampler,
            blit_group,
            uploaded_scene: None,
            drawn: None,
            drawn_preview: false,
            draws: 0,
            preview_draws: 0,
        });
}

fn blit_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    target: &RenderTarget,
    sampler: &wgpu::Sampler,
) -> wgpu::BindGroup {
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("render3d blit"),
        layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(&target.color_view),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::Sampler(sampler),
            },
        ],
    })
}

/// One frame of the 3D view: the scene (uploaded again only when `scene_id` changes) and the
/// camera, at the widget's size in physical pixels; drawn only when one of them changed, with
/// the point budget when only the camera did.
struct View3dCallback {
    scene: Arc<Scene3d>,
    scene_id: u64,
    camera: OrbitCamera,
    size: [u32; 2],
}

impl egui_wgpu::CallbackTrait for View3dCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(r) = resources.get_mut::<View3dResources>() else {
            return Vec::new();
        };
        let key = DrawKey {
            scene_id: self.scene_id,
            camera: self.camera,
            size: self.size,
        };
        if r.drawn == Some(key) && !r.drawn_preview {
            return Vec::new();
        }
        let camera_moved = r.drawn.is_some_and(|d| {
            d.scene_id == key.scene_id && d.size == key.size && d.camera != key.camera
        });
        let [w, h] = self.size;
        if (r.target.width, r.target.height) != (w.max(1), h.max(1)) {
            r.target = RenderTarget::new(device, w, h);
            r.blit_group = blit_group(device, &r.blit_layout, &r.target, &r.sampler);
        }
        r.renderer.set_camera(queue, &self.camera.camera(), w, h);
        if r.uploaded_scene != Some(self.scene_id) {
            r.renderer.upload(device, queue, &self.scene);
            r.uploaded_scene = Some(self.scene_id);
        }
        let preview = camera_moved && r.renderer.has_preview();
        if preview {
            r.target.draw_preview(encoder, &r.renderer);
            r.preview_draws += 1;
        } else {
            r.target.draw(encoder, &r.renderer);
        }
        r.drawn = Some(key);
        r.drawn_preview = preview;
        r.draws += 1;
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        if let Some(r) = resources.get::<View3dResources>() {
            pass.set_pipeline(&r.blit);
            pass.set_bind_group(0, &r.blit_group, &[]);
            pass.draw(0..3, 0..1);
        }
    }
}

/// A screen's 3D panel: the scene it shows, a version that changes with the scene (unique in
/// the process; the renderer uploads a scene once per version) and the orbit camera. The GUI's Collect and
/// Debug screens both draw their central panel with one.
pub struct ScenePanel {
    scene: Arc<Scene3d>,
    version: u64,
    /// The panel's camera.
    pub camera: OrbitCamera,
}

impl Default for ScenePanel {
    fn default() -> Self {
        Self {
            scene: Arc::new(Scene3d::default()),
            version: next_scene_id(),
            camera: OrbitCamera::station_default(),
        }
    }
}

impl ScenePanel {
    /// Shows `scene` from the next frame on.
    pub fn set_scene(&mut self, scene: Scene3d) {
        self.scene = Arc::new(scene);
        self.version = next_scene_id();
    }

    /// The 3D view filling the space left in `ui` ([`view3d`]).
    pub fn show(&mut self, ui: &mut egui::Ui) -> egui::Response {
        let size = ui.available_size();
        view3d(ui, size, self.scene.clone(), self.version, &mut self.camera)
    }
}

/// The 3D view widget filling `size` points: drag to orbit, right- or middle-drag (or
/// shift-drag) to pan, scroll to zoom, double-click to reset the camera. While the camera
/// moves over a big cloud, the view draws at most [`super::renderer::POINT_BUDGET`] points.
pub fn view3d(
    ui: &mut egui::Ui,
    size: egui::Vec2,
    scene: Arc<Scene3d>,
    scene_id: u64,
    camera: &mut OrbitCamera,
) -> egui::Response {
    let (rect, response) = ui.allocate_exact_size(size, egui::Sense::click_and_drag());
    let before = *camera;
    let delta = response.drag_delta();
    let shift = ui.input(|i| i.modifiers.shift);
    let ppp = ui.ctx().pixels_per_point();
    if response.dragged_by(egui::PointerButton::Primary) && !shift {
        camera.orbit(delta.x as f64, delta.y as f64);
    } else if response.dragged() {
        camera.pan(delta.x as f64, delta.y as f64, rect.height() as f64);
    }
    if response.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            camera.zoom(scroll as f64 / 50.0);
        }
    }
    if response.double_clicked() {
        camera.reset();
    }
    // A moving camera draws the point budget's preview; one more frame shows every point.
    if *camera != before {
        ui.ctx().request_repaint();
    }
    let size = [
        (rect.width() * ppp).round() as u32,
        (rect.height() * ppp).round() as u32,
    ];
    ui.painter().add(egui_wgpu::Callback::new_paint_callback(
        rect,
        View3dCallback {
            scene,
            scene_id,
            camera: *camera,
            size,
        },
    ));
    response
}
