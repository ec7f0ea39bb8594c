//! Synthetic episodes built from the recorder's real types, shared by the episode tests and
//! the episode benchmark (`mod episode_fixture;`, or `#[path]` from the bench). Everything is seeded.
#![allow(dead_code)]

use geomvla_recorder::episode::{ArmSample, CameraSpec, EpisodeMeta, EpisodeStatus, Tick};
use geomvla_recorder::station::arm::{JOINTS, JointState};
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_recorder::station::pinhole::CameraIntrinsics;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Episode start time (ns): an arbitrary wall-clock-like origin.
pub const T0: u64 = 1_765_000_000_000_000_000;
/// Control period at 50 Hz.
pub const TICK_NS: u64 = 20_000_000;
/// Camera period at 30 Hz.
pub const FRAME_NS: u64 = 33_333_333;
/// Cameras are offset from the ticks so that "nearest" is not trivial.
pub const FRAME_OFFSET_NS: u64 = 7_000_000;
pub const ARMS: [&str; 2] = ["left", "right"];
pub const CAMERAS: [&str; 3] = ["cam_high", "cam_left_wrist", "cam_right_wrist"];

pub fn intrinsics(width: u32, height: u32) -> CameraIntrinsics {
    CameraIntrinsics {
        fx: 0.9 * width as f64,
        fy: 0.9 * width as f64,
        cx: (width as f64 - 1.0) / 2.0,
        cy: (height as f64 - 1.0) / 2.0,
        width,
        height,
        depth_min: 0.1,
        depth_max: 2.5,
    }
}

/// Metadata of an ALOHA2-like episode with the given cameras.
pub fn meta(episode: u32, cameras: &[&str], width: u32, height: u32, body_id: bool) -> EpisodeMeta {
    EpisodeMeta {
        episode,
        task: "transfer_cube".into(),
        instruction: "pick up the red cube and hand it to the other arm".into(),
        robot: "aloha2-sim".into(),
        station: "aloha2_default".into(),
        arms: ARMS.iter().map(|s| s.to_string()).collect(),
        cameras: cameras
            .iter()
            .map(|c| CameraSpec {
                name: c.to_string(),
                intrinsics: intrinsics(width, height),
                body_id,
            })
            .collect(),
        control_hz: 50.0,
        camera_fps: 30.0,
        status: EpisodeStatus::Recording,
        success: None,
        health: None,
    }
}

fn joint_state(rng: &mut ChaCha8Rng) -> JointState {
    JointState {
        position: std::array::from_fn(|_| rng.random_range(-1.5..1.5)),
        velocity: std::array::from_fn(|_| rng.random_range(-0.5..0.5)),
        effort: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
    }
}

/// Tick `k` at `stamp_ns`: seeded joint states, action and end-effector pose of both arms.
pub fn tick_at(k: u64, stamp_ns: u64) -> Tick {
    let mut rng = ChaCha8Rng::seed_from_u64(1000 + k);
    Tick {
        stamp_ns,
        arms: ARMS
            .iter()
            .map(|_| {
                let follower = joint_state(&mut rng);
                let leader = joint_state(&mut rng);
                let action: [f64; JOINTS] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
                let rot = UnitQuaternion::from_euler_angles(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-1.5..1.5),
                    rng.random_range(-3.0..3.0),
                );
                let t = Translation3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(0.0..0.6),
                );
                ArmSample {
                    follower,
                    leader: Some(leader),
                    action: Some(action),
                    ee_pose: Some(Isometry3::from_parts(t, rot)),
                }
            })
            .collect(),
    }
}

/// Tick `k` on the nominal 50 Hz grid.
pub fn tick(k: u64) -> Tick {
    tick_at(k, T0 + k * TICK_NS)
}

/// Stamp of frame `j` of every camera.
pub fn frame_stamp(j: u64) -> u64 {
    T0 + FRAME_OFFSET_NS + j * FRAME_NS
}

/// Frame `j` of camera `cam` (index `c`) at `stamp_ns`: smooth colour gradients with seeded
/// noise, seeded depth in millimetres with some invalid pixels, and a body-id pattern.
pub fn frame_at(
    cam: &str,
    c: usize,
    j: u64,
    stamp_ns: u64,
    width: u32,
    height: u32,
    body_id: bool,
) -> RgbdFrame {
    let mut rng = ChaCha8Rng::seed_from_u64(((c as u64) << 32) ^ j);
    let n = (width * height) as usize;
    let mut color = Vec::with_capacity(3 * n);
    let mut depth_mm = Vec::with_capacity(n);
    let mut ids = Vec::new();
    let shift = (j * 3 + c as u64 * 40) as u32;
    for v in 0..height {
        for u in 0..width {
            let mut noise = || rng.random_range(0..6u32);
            let r = (u * 200 / width + shift + noise()) % 256;
            let g = (v * 200 / height + noise()) % 256;
            let b = ((u + v) * 100 / (width + height) + 60 + noise()) % 256;
            color.extend_from_slice(&[r as u8, g as u8, b as u8]);
            let d = if rng.random_range(0..100) == 0 {
                0
            } else {
                400 + (u + 2 * v + shift) % 1200 + rng.random_range(0..8)
            };
            depth_mm.push(d as u16);
            if body_id {
                ids.push(((u / 80 + (v / 80) * 8 + c as u32) % 7) as u16);
            }
        }
    }
    RgbdFrame {
        camera: cam.to_string(),
        stamp_ns,
        width,
        height,
        color,
        depth_mm,
        body_id: ids,
    }
}

/// Frame `j` of camera `cam` on the nominal 30 Hz grid.
pub fn frame(cam: &str, c: usize, j: u64, width: u32, height: u32, body_id: bool) -> RgbdFrame {
    frame_at(cam, c, j, frame_stamp(j), width, height, body_id)
}
