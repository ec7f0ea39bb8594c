//! Rendering a scene to an RGBA image with no window: snapshots, benchmarks and tests.

use super::Render3dError;
use super::camera::VirtualCamera;
use super::gpu::Gpu;
use super::renderer::SceneRenderer;
use super::scene::Scene3d;
use super::target::RenderTarget;

/// A headless renderer of one image size.
pub struct OffscreenRenderer {
    gpu: Gpu,
    renderer: SceneRenderer,
    target: RenderTarget,
    readback: wgpu::Buffer,
    padded_row: u32,
}

impl OffscreenRenderer {
    /// A renderer of `width × height` images on `gpu`.
    pub fn new(gpu: Gpu, width: u32, height: u32) -> Self {
        let renderer = SceneRenderer::new(&gpu.device);
        let target = RenderTarget::new(&gpu.device, width, height);
        // Texture → buffer copies need rows aligned to 256 bytes.
        let padded_row = (target.width * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let readback = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render3d readback"),
            size: padded_row as u64 * target.height as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        Self {
            gpu,
            renderer,
            target,
            readback,
            padded_row,
        }
    }

    /// The device it renders on.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Image size in pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.target.width, self.target.height)
    }

    /// Draws the scene uploaded by the last [`OffscreenRenderer::render`] from another camera
    /// and waits for the GPU, without reading back: what a GUI frame costs while the view
    /// orbits (the scene stays on the GPU).
    pub fn redraw(&mut self, camera: &VirtualCamera) -> Result<(), Render3dError> {
        self.redraw_with(camera, RenderTarget::draw)
    }

    /// [`OffscreenRenderer::redraw`] with the point budget
    /// ([`super::renderer::POINT_BUDGET`]): what the GUI draws while its camera moves.
    pub fn redraw_preview(&mut self, camera: &VirtualCamera) -> Result<(), Render3dError> {
        self.redraw_with(camera, RenderTarget::draw_preview)
    }

    fn redraw_with(
        &mut self,
        camera: &VirtualCamera,
        draw: fn(&RenderTarget, &mut wgpu::CommandEncoder, &SceneRenderer),
    ) -> Result<(), Render3dError> {
        let (w, h) = self.size();
        let Gpu { device, queue, .. } = &self.gpu;
        self.renderer.set_camera(queue, camera, w, h);
        let mut encoder = device.create_command_encoder(&Default::default());
        draw(&self.target, &mut encoder, &self.renderer);
        queue.submit([encoder.finish()]);
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Render3dError::Wait(e.to_string()))
    }

    /// Draws `scene` seen by `camera` and reads the image back.
    pub fn render(
        &mut self,
        scene: &Scene3d,
        camera: &VirtualCamera,
    ) -> Result<image::RgbaImage, Render3dError> {
        let (w, h) = self.size();
        let Gpu { device, queue, .. } = &self.gpu;
        self.renderer.prepare(device, queue, scene, camera, w, h);
        let mut encoder = device.create_command_encoder(&Default::default());
        self.target.draw(&mut encoder, &self.renderer);
        encoder.copy_texture_to_buffer(
            self.target.color.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        self.readback.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Render3dError::Wait(e.to_string()))?;
        rx.recv()
            .map_err(|e| Render3dError::Readback(e.to_string()))?
            .map_err(|e| Render3dError::Readback(e.to_string()))?;
        let mut pixels = Vec::with_capacity((w * h * 4) as usize);
        {
            let view = self
                .readback
                .get_mapped_range(..)
                .map_err(|e| Render3dError::Readback(e.to_string()))?;
            for row in view.chunks_exact(self.padded_row as usize) {
                pixels.extend_from_slice(&row[..(w * 4) as usize]);
            }
        }
        self.readback.unmap();
        Ok(image::RgbaImage::from_raw(w, h, pixels).expect("w·h·4 bytes"))
    }
}
