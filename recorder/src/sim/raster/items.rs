//! What the renderer draws: posed, coloured meshes, and the shading settings.

use nalgebra::{Isometry3, Vector3};
use thiserror::Error;

use super::mesh::Mesh;

/// One body to draw: its mesh posed in the base frame, flat colour and id.
#[derive(Clone, Copy, Debug)]
pub struct RenderItem<'a> {
    /// Geometry in the body frame.
    pub mesh: &'a Mesh,
    /// Pose of the body in the base (world) frame: `p_base = T_base_body · p_body`.
    pub t_base_body: Isometry3<f64>,
    /// Albedo, RGB8.
    pub color: [u8; 3],
    /// Id written to [`crate::station::frame::RgbdFrame::body_id`]; 0 means background, so bodies
    /// should use ids ≥ 1.
    pub body_id: u16,
}

/// Shading and clipping settings of a [`super::Rasterizer`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Colour of pixels that show no body.
    pub background: [u8; 3],
    /// Direction *towards* the light in the base frame (any length > 0).
    pub light_dir_base: Vector3<f64>,
    /// Ambient fraction in `[0, 1]`: a face turned away from the light gets
    /// `ambient × colour`, a face facing it `colour`.
    pub ambient: f64,
    /// Distance of the near clipping plane in metres (> 0). Surfaces closer than this are cut
    /// away; surfaces between it and `depth_min` show colour and id but depth 0, like a real
    /// sensor.
    pub near_clip: f64,
}

impl Default for RenderSettings {
    /// Dark grey background, light from above and slightly in front, 35 % ambient, near plane
    /// at 5 mm.
    fn default() -> Self {
        Self {
            background: [32, 32, 40],
            light_dir_base: Vector3::new(0.3, -0.2, 1.0),
            ambient: 0.35,
            near_clip: 0.005,
        }
    }
}

/// Why a frame could not be rendered.
#[derive(Debug, Error, PartialEq)]
pub enum RenderError {
    /// Camera intrinsics the renderer cannot use.
    #[error("camera {camera}: invalid intrinsics: {reason}")]
    BadIntrinsics { camera: String, reason: String },
    /// A pose contains NaN or infinity.
    #[error("camera {camera}: pose {what} is not finite")]
    NonFinitePose { camera: String, what: String },
    /// Settings out of range.
    #[error("invalid render settings: {0}")]
    BadSettings(String),
}
