//! Images produced by RGB-D cameras, real or simulated.

/// Depth value meaning "no measurement" (depth images are u16 millimetres, 0 = invalid).
pub const DEPTH_INVALID: u16 = 0;

/// Body id of pixels that show no simulated body (background).
pub const BODY_NONE: u16 = 0;

/// One RGB-D capture: colour RGB8, depth u16 millimetres and, in simulation, the id of the
/// body each pixel shows. All buffers are row-major, `width * height` pixels.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RgbdFrame {
    /// Camera name as in the station config.
    pub camera: String,
    /// Capture time in nanoseconds.
    pub stamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// RGB8, 3 bytes per pixel.
    pub color: Vec<u8>,
    /// Millimetres, [`DEPTH_INVALID`] where the sensor has no value.
    pub depth_mm: Vec<u16>,
    /// Simulated body id per pixel ([`BODY_NONE`] for background); empty for real cameras.
    pub body_id: Vec<u16>,
}

impl RgbdFrame {
    /// Depth of pixel `(u, v)` in metres, `None` where invalid.
    pub fn depth_m(&self, u: u32, v: u32) -> Option<f64> {
        let d = self.depth_mm[(v * self.width + u) as usize];
        (d != DEPTH_INVALID).then(|| d as f64 / 1000.0)
    }
}
