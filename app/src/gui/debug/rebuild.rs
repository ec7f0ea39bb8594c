//! What the Debug screen builds from the frame on screen: the camera panels (colour images or
//! the calibration overlay) and the 3D scene of the chosen layers.

use super::DebugScreen;
use crate::gui::panels::CameraPanel;
use geomvla_viewer::calibration_overlay::CalibrationOverlay;
use geomvla_viewer::debug_frame::DebugFrame;
use geomvla_viewer::render3d::Scene3d;
use std::time::Instant;

impl DebugScreen {
    pub(super) fn rebuild_scene(&mut self, ctx: &egui::Context) {
        // Taken out for the call (the overlay needs `&mut self`) and put back below.
        let Some(frame) = self.frame.take() else {
            return;
        };
        if self.panels.is_empty() {
            let overlays = if self.calibration_overlay {
                self.overlay_images(&frame)
            } else {
                None
            };
            self.panels = frame
                .cameras
                .iter()
                .enumerate()
                .map(|(i, c)| match &overlays {
                    Some(o) => CameraPanel::with_color(ctx, c, &o[i]),
                    None => CameraPanel::new(ctx, c),
                })
                .collect();
        }
        if self.scene_layers != Some(self.layers) {
            let t = Instant::now();
            self.view
                .set_scene(Scene3d::from_frame(&frame, &self.layers));
            self.scene_ms = t.elapsed().as_secs_f64() * 1e3;
            self.scene_layers = Some(self.layers);
        }
        self.frame = Some(frame);
    }

    /// The calibration overlay of `frame`'s cameras through the source's station (the
    /// screen's own when the source has none); on an error it is shown and the overlay
    /// turned off.
    fn overlay_images(&mut self, frame: &DebugFrame) -> Option<Vec<Vec<u8>>> {
        let station = self.source_station.as_ref().unwrap_or(&self.station);
        let result = match &mut self.overlay {
            Some(o) => o.images(frame),
            None => CalibrationOverlay::new(station).and_then(|o| {
                let o = self.overlay.insert(o);
                o.images(frame)
            }),
        };
        match result {
            Ok(images) => Some(images),
            Err(e) => {
                self.error = Some(format!("calibration overlay: {e}"));
                self.calibration_overlay = false;
                None
            }
        }
    }
}
