//! Recording health: achieved control rate, camera frame rates, drops and jitter, flagged
//! unhealthy below 90 % of the target rates.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Fraction of a target rate below which an episode is unhealthy.
pub const HEALTHY_FRACTION: f64 = 0.9;

/// How well an episode was recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Health {
    /// Mean control-loop rate in Hz over the episode (ticks recorded / duration).
    pub control_hz: f64,
    /// Target control rate in Hz (ALOHA: 50).
    pub target_control_hz: f64,
    /// Mean frame rate in Hz per camera.
    pub camera_fps: BTreeMap<String, f64>,
    /// Target camera frame rate in Hz.
    pub target_camera_fps: f64,
    /// Ticks and frames the recorder had to drop because its queue was full.
    pub dropped_frames: u64,
    /// Largest deviation of a control tick interval from the target period, milliseconds.
    pub worst_jitter_ms: f64,
    /// Whether the control rate and every camera rate reached [`HEALTHY_FRACTION`] of their
    /// targets (drops count through the rates they lower).
    pub healthy: bool,
}

impl Health {
    /// Health from the stamps of the control ticks and of each camera's frames (nanoseconds,
    /// increasing) and the number of dropped items. Rates use `(n - 1) / (last - first)`;
    /// a stream with fewer than two stamps has rate 0.
    pub fn from_stamps(
        tick_stamps: &[u64],
        target_control_hz: f64,
        camera_stamps: &BTreeMap<String, Vec<u64>>,
        target_camera_fps: f64,
        dropped_frames: u64,
    ) -> Self {
        let period_ms = 1000.0 / target_control_hz;
        let worst_jitter_ms = tick_stamps
            .windows(2)
            .map(|w| (w[1].saturating_sub(w[0]) as f64 / 1e6 - period_ms).abs())
            .fold(0.0, f64::max);
        let camera_fps: BTreeMap<String, f64> = camera_stamps
            .iter()
            .map(|(cam, s)| (cam.clone(), rate_hz(s)))
            .collect();
        let mut health = Self {
            control_hz: rate_hz(tick_stamps),
            target_control_hz,
            camera_fps,
            target_camera_fps,
            dropped_frames,
            worst_jitter_ms,
            healthy: false,
        };
        health.healthy = health.meets_targets();
        health
    }

    /// Whether the control rate and every camera rate reach [`HEALTHY_FRACTION`] of their
    /// targets.
    pub fn meets_targets(&self) -> bool {
        self.control_hz >= HEALTHY_FRACTION * self.target_control_hz
            && self
                .camera_fps
                .values()
                .all(|&fps| fps >= HEALTHY_FRACTION * self.target_camera_fps)
    }
}

/// Mean rate of increasing stamps in Hz: `(n - 1) / (last - first)`, 0 for fewer than two.
pub fn rate_hz(stamps: &[u64]) -> f64 {
    match (stamps.first(), stamps.last()) {
        (Some(&a), Some(&b)) if stamps.len() >= 2 && b > a => {
            (stamps.len() - 1) as f64 / ((b - a) as f64 / 1e9)
        }
        _ => 0.0,
    }
}
