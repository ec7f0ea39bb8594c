//! Seeded synthetic predictions for the renderer's tests and benchmarks. They are not policy
//! outputs: they give every prediction layer (anchors, trajectories, tokens, action chunk)
//! known, reproducible geometry to draw.

use crate::debug_frame::{DebugFrame, EePathStep, PointCloud, PolicyFrame};
use nalgebra::{Translation3, Vector3};

/// Anchors on a side of the 20 × 20 grid.
pub const ANCHOR_GRID: usize = 20;

/// splitmix64: a small seeded generator, uniform in [-1, 1).
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }
}

/// A prediction over `frame`'s cloud: 400 anchors on an even grid of cloud points, each
/// with a trajectory of `horizon + 1` points drifting up and sideways by seeded amounts,
/// tokens on every 97th cloud point, and an action chunk 2 cm above the recorded future.
pub fn synthetic_prediction(frame: &DebugFrame, horizon: usize, seed: u64) -> PolicyFrame {
    let mut noise = Noise(seed);
    let cloud = &frame.cloud.positions;
    let n = ANCHOR_GRID * ANCHOR_GRID;
    let anchors: Vec<[f32; 3]> = (0..n)
        .map(|i| cloud.get(i * cloud.len() / n).copied().unwrap_or([0.0; 3]))
        .collect();
    let trajectories = anchors
        .iter()
        .map(|a| {
            let v = [
                noise.next() * 0.01,
                noise.next() * 0.01,
                0.005 + noise.next().abs() * 0.01,
            ];
            (0..=horizon)
                .map(|k| std::array::from_fn(|j| a[j] + v[j] * k as f32))
                .collect()
        })
        .collect();
    let tokens: Vec<[f32; 3]> = cloud.iter().step_by(97).copied().collect();
    let token_norms = tokens.iter().map(|_| noise.next().abs() * 10.0).collect();
    let actions = frame
        .recorded_future
        .iter()
        .map(|path| {
            path.iter()
                .map(|s| EePathStep {
                    pose: Translation3::from(Vector3::new(0.0, 0.0, 0.02)) * s.pose,
                    gripper_open: s.gripper_open,
                })
                .collect()
        })
        .collect();
    PolicyFrame {
        anchor_valid: vec![true; anchors.len()],
        anchors,
        trajectories,
        tokens,
        token_norms,
        actions,
        trained: false,
        timings: Default::default(),
        warnings: Vec::new(),
    }
}

/// `cloud` resampled to exactly `count` points (repeating points when it has fewer), for
/// benchmarks at a fixed size.
pub fn resample_cloud(cloud: &PointCloud, count: usize) -> PointCloud {
    if cloud.is_empty() {
        return PointCloud::default();
    }
    let pick = |i: usize| i * cloud.len() / count.max(1) % cloud.len();
    PointCloud {
        positions: (0..count).map(|i| cloud.positions[pick(i)]).collect(),
        colors: (0..count).map(|i| cloud.colors[pick(i)]).collect(),
    }
}
