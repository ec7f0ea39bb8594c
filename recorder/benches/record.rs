//! Recording benchmark: a 60 s real-time recording of the simulated station with its three
//! 640×480 RGB-D cameras at 30 fps and the control loop at 50 Hz, once with the MCAP writer
//! and once with it disabled (everything else identical), reporting dropped frames,
//! control-loop jitter, achieved rates and the file size per minute.
//!
//! `cargo bench --profile dev -p geomvla-recorder --bench record`
//! (`GEOMVLA_BENCH_SECONDS=10` for a shorter run).

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::leader::{Leader, LeaderError, LeaderInput, LeaderOutput};
use geomvla_recorder::devices::robot::SimRobot;
use geomvla_recorder::episode::WriterOptions;
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::record::{RecordOptions, Recorder, SessionReport};
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::arm::{JOINTS, START_POSE};
use geomvla_recorder::teleop::ControlLoop;

/// A leader sweeping the waist and wrist slowly for as long as the episode lasts.
struct Sweep {
    t: f64,
}

impl Leader for Sweep {
    fn name(&self) -> &str {
        "sweep"
    }
    fn read(&mut self, input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        self.t += input.dt;
        let mut q = [0.0; JOINTS];
        q[..6].copy_from_slice(&START_POSE);
        q[0] = 0.4 * (0.5 * self.t).sin();
        q[4] = -0.3 + 0.2 * (0.7 * self.t).sin();
        q[6] = 0.4;
        Ok(LeaderOutput {
            target: q,
            state: None,
            done: false,
        })
    }
}

fn run(seconds: f64, write: bool) -> (SessionReport, f64) {
    let station = StationConfig::builtin_sim().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let task = Task::StackBlocks;
    let gripper = station.arms[0].gripper;
    let control = ControlLoop::new(
        Box::new(SimRobot::new(station.clone(), task, 0)),
        Box::new(Sweep { t: 0.0 }),
        gripper,
        station.control_hz,
    );
    let options = RecordOptions {
        task: task.name().into(),
        instruction: task.instruction().into(),
        sim_task: Some(task),
        robot: "aloha2-sim".into(),
        seed: 0,
        lifecycle: LifecycleConfig {
            countdown_ns: 0,
            time_limit_ns: (seconds * 1e9) as u64,
            reset_ns: 0,
            episodes: 1,
        },
        pacing: Pacing::RealTime,
        writer: WriterOptions {
            queue_capacity: 256,
            ..WriterOptions::default()
        },
        write,
        out: dir.path().to_path_buf(),
    };
    let t0 = std::time::Instant::now();
    let report = Recorder::new(station, control, options)
        .with_sim_cameras()
        .run()
        .unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let bytes = report
        .episodes
        .first()
        .map(|e| std::fs::metadata(dir.path().join(&e.file)).unwrap().len())
        .unwrap_or(0);
    println!(
        "{}: {:.1} s wall, {} ticks ({:.2} Hz), skipped deadlines {}, dropped ticks {}",
        if write { "writer on " } else { "writer off" },
        wall,
        report.control.ticks,
        report.control.ticks as f64 / seconds,
        report.control.skipped,
        report.control.dropped_ticks
    );
    let j = &report.control.jitter;
    println!("  control thread real-time: {:?}", report.control.realtime);
    println!(
        "  control jitter: p50 {:.3} ms, p99 {:.3} ms, worst {:.3} ms",
        j.quantile(0.5) * 1e3,
        j.quantile(0.99) * 1e3,
        j.worst() * 1e3
    );
    for c in &report.cameras {
        println!(
            "  camera {:<6} captured {:>5} ({:.1} fps), recorded {:>5}, dropped by writer {}",
            c.camera,
            c.captured,
            c.captured as f64 / seconds,
            c.recorded,
            c.dropped
        );
    }
    if let Some(e) = report.episodes.first() {
        println!(
            "  health: control {:.1} Hz, fps {:?}, dropped {}, worst jitter {:.2} ms, healthy {}",
            e.health.control_hz,
            e.health.camera_fps,
            e.health.dropped_frames,
            e.health.worst_jitter_ms,
            e.health.healthy
        );
        println!(
            "  file: {:.1} MB, {:.1} MB per minute",
            bytes as f64 / 1e6,
            bytes as f64 / 1e6 * 60.0 / e.duration_s.max(1e-9)
        );
    }
    (report, wall)
}

fn main() {
    let seconds: f64 = std::env::var("GEOMVLA_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    println!(
        "record: {seconds} s real time, 3 × 640×480 RGB-D at 30 fps, control 50 Hz, {} cores",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let (on, _) = run(seconds, true);
    let (off, _) = run(seconds, false);
    let p99 = |r: &SessionReport| r.control.jitter.quantile(0.99);
    let fps = |r: &SessionReport| r.cameras.iter().map(|c| c.captured).sum::<u64>() as f64;
    println!(
        "writer on / off: control p99 jitter {:.2}×, frames captured {:.2}×",
        p99(&on) / p99(&off).max(1e-9),
        fps(&on) / fps(&off).max(1.0)
    );
}
