//! Recording health: achieved control rate, camera frame rates over the whole episode, the
//! longest gap of each stream, drops and jitter; flagged unhealthy below 90 % of the target
//! rates or with a gap over ten target periods (a camera that stops mid-episode).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Fraction of a target rate below which an episode is unhealthy.
pub const HEALTHY_FRACTION: f64 = 0.9;
/// Target periods a stream may go without an item before the episode is unhealthy.
pub const MAX_GAP_PERIODS: f64 = 10.0;

/// How well an episode was recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Health {
    /// Mean control-loop rate in Hz over the episode (ticks recorded / duration).
    pub control_hz: f64,
    /// Target control rate in Hz (ALOHA: 50).
    pub target_control_hz: f64,
    /// Mean frame rate in Hz per camera over the episode's span (from the first item of any
    /// stream to the last): a camera that stops early (or starts late) is rated over the
    /// whole span, so it shows a low rate.
    pub camera_fps: BTreeMap<String, f64>,
    /// Longest time without a control tick, milliseconds.
    #[serde(default)]
    pub control_longest_gap_ms: f64,
    /// Longest time without a frame per camera, milliseconds, counting from the episode's
    /// start to its first frame and from its last frame to the episode's end.
    #[serde(default)]
    pub camera_longest_gap_ms: BTreeMap<String, f64>,
    /// Target camera frame rate in Hz.
    pub target_camera_fps: f64,
    /// Ticks and frames the recorder had to drop because its queue was full.
    pub dropped_frames: u64,
    /// Frames each camera dropped during the episode for want of a partner stream (a colour
    /// frame with no depth frame near it in time, or a depth frame no colour frame took);
    /// 0 for a single-stream camera. Empty in episodes recorded before it was kept.
    #[serde(default)]
    pub camera_unpaired: BTreeMap<String, u64>,
    /// Largest deviation of a control tick interval from the target period, milliseconds.
    pub worst_jitter_ms: f64,
    /// Whether the control rate and every camera rate reached [`HEALTHY_FRACTION`] of their
    /// targets (drops count through the rates they lower) and no stream went more than
    /// [`MAX_GAP_PERIODS`] target periods without an item.
    pub healthy: bool,
}

impl Health {
    /// Health from the stamps of the control ticks and of each camera's frames (nanoseconds,
    /// increasing) and the number of dropped items. The control rate is
    /// `(n - 1) / (last - first)` of the ticks; a camera's is the same of its frames when they
    /// reach both ends of the episode's span (every stream's first to last stamp) to within a
    /// frame period, else its `n - 1` intervals over that span. A stream with fewer than two
    /// stamps has rate 0.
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
        let streams = || std::iter::once(tick_stamps).chain(camera_stamps.values().map(|s| &s[..]));
        let span = streams()
            .filter_map(|s| Some((*s.first()?, *s.last()?)))
            .reduce(|(a, b), (c, d)| (a.min(c), b.max(d)));
        let camera_fps: BTreeMap<String, f64> = camera_stamps
            .iter()
            .map(|(cam, s)| (cam.clone(), span.map_or(0.0, |span| rate_over(s, span))))
            .collect();
        let camera_longest_gap_ms = camera_stamps
            .iter()
            .map(|(cam, s)| {
                (
                    cam.clone(),
                    span.map_or(0.0, |span| longest_gap_ms(s, span)),
                )
            })
            .collect();
        let control_longest_gap_ms = match (tick_stamps.first(), tick_stamps.last()) {
            (Some(&a), Some(&b)) => longest_gap_ms(tick_stamps, (a, b)),
            _ => 0.0,
        };
        let mut health = Self {
            control_hz: rate_hz(tick_stamps),
            target_control_hz,
            camera_fps,
            control_longest_gap_ms,
            camera_longest_gap_ms,
            target_camera_fps,
            dropped_frames,
            camera_unpaired: BTreeMap::new(),
            worst_jitter_ms,
            healthy: false,
        };
        health.healthy = health.meets_targets();
        health
    }

    /// Whether the control rate and every camera rate reach [`HEALTHY_FRACTION`] of their
    /// targets and no stream's longest gap exceeds [`MAX_GAP_PERIODS`] target periods.
    pub fn meets_targets(&self) -> bool {
        let control_gap_ms = MAX_GAP_PERIODS * 1000.0 / self.target_control_hz;
        let camera_gap_ms = MAX_GAP_PERIODS * 1000.0 / self.target_camera_fps;
        self.control_hz >= HEALTHY_FRACTION * self.target_control_hz
            && self.control_longest_gap_ms <= control_gap_ms
            && self
                .camera_fps
                .values()
                .all(|&fps| fps >= HEALTHY_FRACTION * self.target_camera_fps)
            && self
                .camera_longest_gap_ms
                .values()
                .all(|&gap| gap <= camera_gap_ms)
    }
}

/// The rate of `stamps` in an episode spanning `(first, last)`, Hz: its own
/// `(n - 1) / (last - first)` when its frames reach both ends of the episode to within one of
/// its own periods, else its `n - 1` intervals over the whole span (a stream that stopped or
/// started late); 0 for fewer than two stamps.
fn rate_over(stamps: &[u64], (first, last): (u64, u64)) -> f64 {
    let own = rate_hz(stamps);
    let (Some(&a), Some(&b)) = (stamps.first(), stamps.last()) else {
        return 0.0;
    };
    if own == 0.0 || last <= first {
        return own;
    }
    let period_ns = 1e9 / own;
    let covers = (a - first) as f64 <= period_ns && (last - b) as f64 <= period_ns;
    if covers {
        own
    } else {
        (stamps.len() - 1) as f64 / ((last - first) as f64 / 1e9)
    }
}

/// The longest time in `(first, last)` without a stamp, milliseconds: between consecutive
/// stamps, before the first and after the last (the whole span for no stamps).
fn longest_gap_ms(stamps: &[u64], (first, last): (u64, u64)) -> f64 {
    let (Some(&a), Some(&b)) = (stamps.first(), stamps.last()) else {
        return last.saturating_sub(first) as f64 / 1e6;
    };
    stamps
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .chain([a.saturating_sub(first), last.saturating_sub(b)])
        .max()
        .unwrap_or(0) as f64
        / 1e6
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
