//! Shared setup of the recording tests: a simulated station with small cameras and a
//! recorder for the scripted expert.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::leader::{Leader, ScriptedLeader};
use geomvla_recorder::devices::robot::SimRobot;
use geomvla_recorder::episode::WriterOptions;
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::record::{RecordOptions, Recorder};
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::teleop::ControlLoop;

pub const S: u64 = 1_000_000_000;

/// The built-in station with 160×120 cameras (same fields of view), so tests stay fast.
pub fn small_station() -> StationConfig {
    let text = geomvla_assets::ALOHA2_SIM_STATION
        .replace("width = 640", "width = 160")
        .replace("height = 480", "height = 120")
        .replace("fx = 460.0", "fx = 115.0")
        .replace("fy = 460.0", "fy = 115.0")
        .replace("cx = 319.5", "cx = 79.5")
        .replace("cy = 239.5", "cy = 59.5");
    let s = StationConfig::from_toml_str(&text, "small_station.toml", None).unwrap();
    assert!(s.cameras.iter().all(|c| c.intrinsics.width == 160));
    s
}

/// A recorder of the scripted `task` expert on `station`.
pub fn scripted_recorder(
    station: StationConfig,
    task: Task,
    out: &Path,
    lifecycle: LifecycleConfig,
    pacing: Pacing,
) -> Recorder {
    let leader = ScriptedLeader::new(task, station.arms[0].gripper);
    leader_recorder(station, task, out, lifecycle, pacing, leader)
}

/// A recorder of `leader` (for example a disturbed scripted expert, or the calibration
/// sweep) on `station`, laid out for `task`.
pub fn leader_recorder(
    station: StationConfig,
    task: Task,
    out: &Path,
    lifecycle: LifecycleConfig,
    pacing: Pacing,
    leader: impl Leader + 'static,
) -> Recorder {
    let gripper = station.arms[0].gripper;
    let robot = SimRobot::new(station.clone(), task, 3);
    let control = ControlLoop::new(
        Box::new(robot),
        Box::new(leader),
        gripper,
        station.control_hz,
    );
    let options = record_options(task, out, lifecycle, pacing);
    Recorder::new(station, control, options)
}

/// What the fixture's recorders record: `task` on layout seed 3 into `out`.
pub fn record_options(
    task: Task,
    out: &Path,
    lifecycle: LifecycleConfig,
    pacing: Pacing,
) -> RecordOptions {
    RecordOptions {
        task: task.name().into(),
        instruction: task.instruction().into(),
        sim_task: Some(task),
        robot: "aloha2-sim".into(),
        seed: 3,
        lifecycle,
        pacing,
        writer: WriterOptions {
            queue_capacity: 1024,
            ..WriterOptions::default()
        },
        write: true,
        out: out.to_path_buf(),
    }
}

/// Records one episode of `leader` on the small station (stack_blocks layout, simulated
/// pacing, cameras on) into `dir`, at most `seconds` long: the episode's file.
pub fn record_one_episode(dir: &Path, seconds: f64, leader: impl Leader + 'static) -> PathBuf {
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: (seconds * S as f64) as u64,
        reset_ns: 0,
        episodes: 1,
    };
    let report = leader_recorder(
        small_station(),
        Task::StackBlocks,
        dir,
        lifecycle,
        Pacing::Simulated,
        leader,
    )
    .with_sim_cameras()
    .run()
    .unwrap();
    dir.join(&report.episodes[0].file)
}
