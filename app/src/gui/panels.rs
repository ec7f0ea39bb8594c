//! Camera panels: colour and colour-mapped depth of each camera as egui textures.

use geomvla_viewer::debug_frame::CameraFrame;
use geomvla_viewer::render3d::snapshot::depth_panel;

/// Textures of one camera's colour and depth.
pub struct CameraPanel {
    pub name: String,
    color: egui::TextureHandle,
    depth: egui::TextureHandle,
    aspect: f32,
}

fn image(w: u32, h: u32, rgb: &[u8]) -> egui::ColorImage {
    egui::ColorImage::from_rgb([w as usize, h as usize], rgb)
}

impl CameraPanel {
    /// Uploads `camera`'s images.
    pub fn new(ctx: &egui::Context, camera: &CameraFrame) -> Self {
        Self::with_color(ctx, camera, &camera.rgb)
    }

    /// Uploads `camera`'s depth and `rgb` (its size, e.g. a calibration overlay) as its
    /// colour image.
    pub fn with_color(ctx: &egui::Context, camera: &CameraFrame, rgb: &[u8]) -> Self {
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        let opts = egui::TextureOptions::LINEAR;
        Self {
            name: camera.name.clone(),
            color: ctx.load_texture(format!("{} colour", camera.name), image(w, h, rgb), opts),
            depth: ctx.load_texture(
                format!("{} depth", camera.name),
                image(w, h, &depth_panel(camera)),
                opts,
            ),
            aspect: w as f32 / h.max(1) as f32,
        }
    }

    /// The camera's name over its colour and depth images, `width` points wide each.
    pub fn show(&self, ui: &mut egui::Ui, width: f32) {
        ui.vertical(|ui| {
            ui.label(&self.name);
            let size = egui::vec2(width, width / self.aspect);
            ui.image((self.color.id(), size));
            ui.image((self.depth.id(), size));
        });
    }
}

/// All cameras in a row.
pub fn show_row(ui: &mut egui::Ui, panels: &[CameraPanel], width: f32) {
    ui.horizontal(|ui| {
        for p in panels {
            p.show(ui, width);
        }
    });
}
