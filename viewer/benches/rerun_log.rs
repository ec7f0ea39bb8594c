//! Cost of logging one full prediction frame to Rerun: the time on the calling thread
//! (`Logger::submit`, with and without cloning the frame first) and the logger thread's
//! throughput into an `.rrd` file and into memory.
//!
//! The frame: the built-in station's 3 cameras (640×480 RGB-D, rendered), a 100 k-point
//! cloud lifted from them, 400 anchors × (15 + 1) trajectory points, 1154 tokens, a 16-step
//! action chunk and the recorded future.
//!
//! `cargo bench --profile dev -p geomvla-viewer --bench rerun_log`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use geomvla_recorder::sim::{SimWorld, StationCameras, Task};
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::cloud::{camera_frame, lift_cloud};
use geomvla_viewer::debug_frame::{DebugFrame, EePathStep, PolicyFrame};
use geomvla_viewer::rerun_log::{
    FrameLogOptions, FrameLogger, Logger, SinkSpec, blueprint, open_sink,
};
use geomvla_viewer::robot_pose::pose_arm;
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const FRAMES: usize = 200;

fn full_frame(i: u64) -> DebugFrame {
    let station = StationConfig::builtin_sim().unwrap();
    let world = SimWorld::new(station.clone(), Task::StackBlocks.layout(0));
    let mut cams = StationCameras::new(&world).unwrap();
    let cameras: Vec<_> = (0..station.cameras.len())
        .map(|c| {
            let f = cams.render(&world, c).unwrap();
            camera_frame(&f, station.cameras[c].intrinsics, world.camera_pose(c))
        })
        .collect();
    // Every valid pixel, thinned evenly to 100 k points over all three cameras.
    let mut cloud = lift_cloud(&cameras, 1);
    let n = cloud.len();
    assert!(n >= 100_000, "{n} valid depth pixels");
    let picks: Vec<usize> = (0..100_000).map(|k| k * n / 100_000).collect();
    cloud.positions = picks.iter().map(|&i| cloud.positions[i]).collect();
    cloud.colors = picks.iter().map(|&i| cloud.colors[i]).collect();
    assert_eq!(cloud.len(), 100_000, "enough valid depth for 100 k points");
    let mut rng = ChaCha8Rng::seed_from_u64(i);
    let anchors: Vec<[f32; 3]> = (0..400)
        .map(|_| {
            [
                rng.random_range(0.1..0.6),
                rng.random_range(-0.3..0.3),
                0.02,
            ]
        })
        .collect();
    let trajectories = anchors
        .iter()
        .map(|a| {
            (0..16)
                .map(|k| [a[0] + 0.003 * k as f32, a[1], a[2] + 0.002 * k as f32])
                .collect()
        })
        .collect();
    let model = Arc::new(station.arms[0].follower.clone());
    let arm = pose_arm(&station.arms[0], &model, &world.joint_state(0).position);
    let chunk: Vec<EePathStep> = (0..16)
        .map(|k| EePathStep {
            pose: arm.ee_pose * Isometry3::translation(0.005 * k as f64, 0.0, 0.0),
            gripper_open: 1.0 - k as f64 / 16.0,
        })
        .collect();
    DebugFrame {
        frame: i,
        time_s: i as f64 * 0.02,
        instruction: Task::StackBlocks.instruction().into(),
        cameras,
        cloud,
        body_names: Vec::new(),
        objects: Vec::new(),
        arms: vec![arm],
        prediction: Some(PolicyFrame {
            anchor_valid: vec![true; 400],
            anchors,
            trajectories,
            tokens: (0..1154)
                .map(|_| [rng.random_range(0.0..0.6), rng.random_range(-0.3..0.3), 0.0])
                .collect(),
            token_norms: (0..1154).map(|_| rng.random_range(0.0..3.0)).collect(),
            actions: vec![chunk.clone()],
            ..PolicyFrame::default()
        }),
        recorded_future: vec![
            chunk
                .iter()
                .map(|s| EePathStep {
                    pose: s.pose * Isometry3::translation(0.0, 0.0, 0.01),
                    ..*s
                })
                .collect(),
        ],
        action_error: None,
        alternatives: Vec::new(),
    }
}

/// CPU time of the calling thread (it excludes time the thread was preempted, which on this
/// shared 2-core machine dominates the wall-clock tail).
fn thread_cpu() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for clock_gettime to fill.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

fn quantile(v: &mut [Duration], q: f64) -> f64 {
    v.sort();
    v[((v.len() - 1) as f64 * q).round() as usize].as_secs_f64() * 1e3
}

fn main() {
    let base = full_frame(0);
    let cams: Vec<String> = base.cameras.iter().map(|c| c.name.clone()).collect();
    let arms = vec!["right".to_string()];
    // Each frame gets new camera pixels, as a live stream would (the logger skips unchanged
    // images).
    let frames: Vec<DebugFrame> = (0..FRAMES as u64)
        .map(|i| {
            let mut f = base.clone();
            f.frame = i;
            f.time_s = i as f64 * 0.02;
            for c in &mut f.cameras {
                c.rgb[0] = i as u8;
                c.depth_mm[0] = i as u16;
            }
            f.cloud.positions[0][2] += i as f32 * 1e-3;
            f
        })
        .collect();

    // 1. Calling thread: submit (move) and clone + submit, into a logger writing an .rrd.
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("bench.rrd");
    let opened = open_sink(
        &SinkSpec::Save(rrd.clone()),
        "bench",
        blueprint(&cams, &arms),
    )
    .unwrap();
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), 4);
    let (mut submit, mut clone_submit) = (Vec::new(), Vec::new());
    let (mut submit_cpu, mut clone_submit_cpu) = (Vec::new(), Vec::new());
    let started = Instant::now();
    for (i, f) in frames.iter().enumerate() {
        if i % 2 == 0 {
            let owned = f.clone();
            let (t, c) = (Instant::now(), thread_cpu());
            logger.submit(owned);
            submit.push(t.elapsed());
            submit_cpu.push(thread_cpu() - c);
        } else {
            let (t, c) = (Instant::now(), thread_cpu());
            logger.submit(f.clone());
            clone_submit.push(t.elapsed());
            clone_submit_cpu.push(thread_cpu() - c);
        }
        // A 10 Hz policy loop.
        let due = started + Duration::from_millis(100 * (i as u64 + 1));
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let stats = logger.finish().unwrap();
    println!(
        "caller wall: submit (move) p50 {:.4} ms p99 {:.4} ms; clone + submit p50 {:.3} ms p99 {:.3} ms (target <= 2 ms)",
        quantile(&mut submit, 0.5),
        quantile(&mut submit, 0.99),
        quantile(&mut clone_submit, 0.5),
        quantile(&mut clone_submit, 0.99),
    );
    println!(
        "caller CPU:  submit (move) p50 {:.4} ms p99 {:.4} ms; clone + submit p50 {:.3} ms p99 {:.3} ms",
        quantile(&mut submit_cpu, 0.5),
        quantile(&mut submit_cpu, 0.99),
        quantile(&mut clone_submit_cpu, 0.5),
        quantile(&mut clone_submit_cpu, 0.99),
    );
    println!(
        "at 10 Hz into .rrd: {} logged, {} dropped, logger thread busy {:.1} ms per frame, file {:.1} MB",
        stats.logged,
        stats.dropped,
        stats.busy_s * 1e3 / stats.logged.max(1) as f64,
        std::fs::metadata(&rrd).map_or(0, |m| m.len()) as f64 / 1e6
    );

    // 2. Logger throughput, as fast as it goes (blocking submit), into an .rrd and memory.
    for sink in [
        SinkSpec::Save(dir.path().join("fast.rrd")),
        SinkSpec::Memory,
    ] {
        let opened = open_sink(&sink, "bench", blueprint(&cams, &arms)).unwrap();
        let logger = Logger::start(opened.rec, FrameLogOptions::default(), 4);
        let t = Instant::now();
        for f in &frames {
            logger.submit_blocking(f.clone());
        }
        let stats = logger.finish().unwrap();
        let wall = t.elapsed().as_secs_f64();
        println!(
            "throughput into {}: {:.1} frames/s ({} frames in {:.2} s incl. flush; {:.1} ms logging per frame)",
            match sink {
                SinkSpec::Memory => "memory",
                _ => ".rrd",
            },
            FRAMES as f64 / wall,
            stats.logged,
            wall,
            stats.busy_s * 1e3 / stats.logged.max(1) as f64
        );
        drop(opened.memory);
    }

    // 3. Conversion alone, raw images instead of JPEG.
    let opened = open_sink(&SinkSpec::Memory, "bench", blueprint(&cams, &arms)).unwrap();
    let mut fl = FrameLogger::new(FrameLogOptions {
        jpeg_quality: None,
        ..FrameLogOptions::default()
    });
    let t = Instant::now();
    for f in frames.iter().take(20) {
        fl.log(&opened.rec, f).unwrap();
    }
    println!(
        "FrameLogger::log with raw images: {:.1} ms per frame",
        t.elapsed().as_secs_f64() * 1e3 / 20.0
    );
}
