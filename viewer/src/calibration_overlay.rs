//! The calibration overlay for any frame the viewer shows (what `geomvla calib check
//! --overlay` writes for one frame): each camera's colour image with the table and the
//! follower at the frame's joint state rendered through the station's calibration, their
//! outlines drawn on (robot green, table blue) and red where the measured depth is off the
//! rendering by more than `geomvla_recorder::calibration::OVERLAY_OFF_MM`. A calibrated camera
//! shows the outlines on the edges and little red; a mount that is off shows a red band. A
//! frame's camera image can be up to a control period older than its joint state (cameras at
//! 30 fps, control at 50 Hz), so a moving arm's edge may show a few red pixels; `calib check`
//! pairs each image with the tick nearest its capture instead.

use geomvla_recorder::calibration::{CalibrationError, StationRenderer, overlay, t_base_cam};
use geomvla_recorder::station::StationConfig;

use crate::debug_frame::DebugFrame;

/// A station's renderer for overlays, built once (its meshes) and used frame after frame.
pub struct CalibrationOverlay {
    station: StationConfig,
    renderer: StationRenderer,
}

impl CalibrationOverlay {
    /// The overlay of `station`'s calibration.
    pub fn new(station: &StationConfig) -> Result<Self, CalibrationError> {
        Ok(Self {
            renderer: StationRenderer::new(station)?,
            station: station.clone(),
        })
    }

    /// The station it renders.
    pub fn station(&self) -> &StationConfig {
        &self.station
    }

    /// The overlay (RGB8, the camera's size) of every camera of `frame`, in its order. A
    /// camera the station does not have, or of another size, or a frame with other arms, is
    /// an error naming it.
    pub fn images(&mut self, frame: &DebugFrame) -> Result<Vec<Vec<u8>>, CalibrationError> {
        let s = &self.station;
        if frame.arms.len() != s.arms.len() {
            return Err(CalibrationError::Invalid(format!(
                "the frame has {} arm(s), station `{}` {}",
                frame.arms.len(),
                s.name,
                s.arms.len()
            )));
        }
        let joints: Vec<_> = frame.arms.iter().map(|a| a.joints).collect();
        frame
            .cameras
            .iter()
            .map(|cam| {
                let c = s
                    .cameras
                    .iter()
                    .position(|sc| sc.name == cam.name)
                    .ok_or_else(|| {
                        CalibrationError::Invalid(format!(
                            "station `{}` has no camera `{}`",
                            s.name, cam.name
                        ))
                    })?;
                let k = &s.cameras[c].intrinsics;
                let size = (cam.intrinsics.width, cam.intrinsics.height);
                if size != (k.width, k.height) {
                    return Err(CalibrationError::Invalid(format!(
                        "camera `{}` frames are {}×{}, station `{}` says {}×{}",
                        cam.name, size.0, size.1, s.name, k.width, k.height
                    )));
                }
                let t = t_base_cam(s, c, &joints)?;
                let rendered = self.renderer.render(s, &joints, c, &t)?;
                Ok(overlay(&cam.rgb, &rendered, &cam.depth_mm))
            })
            .collect()
    }
}
