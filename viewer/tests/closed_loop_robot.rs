//! The real-robot closed loop against the real Dynamixel driver on an emulated ALOHA2
//! follower, with live cameras on their own threads: the emergency-stop key halts the run
//! and the follower holds within its limits.

mod fixture;

use std::time::Duration;

use fixture::*;
use geomvla_recorder::arm::{JOINTS, START_POSE};
use geomvla_recorder::cameras::{Camera, CameraError};
use geomvla_recorder::dynamixel::{
    DynamixelArm, EmulatedBus, EmulatorConfig, RigConfig, servos_for_arm,
};
use geomvla_recorder::episode::CameraSpec;
use geomvla_recorder::frame::RgbdFrame;
use geomvla_recorder::leader::keyboard::KeyboardSource;
use geomvla_recorder::sim::{SimWorld, StationCameras, Task};
use geomvla_recorder::teleop::{ArmRobot, Pacing, Robot};
use geomvla_viewer::closed_loop::{LiveFrames, LoopRobot, RunOptions, run_robot};
use geomvla_viewer::policy_runner::PolicyRunner;

const RIG_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/rig/aloha2_right.toml"
);

/// A camera that delivers the same RGB-D frame at 50 fps (a stand-in for an RGB-D sensor).
struct StillCamera {
    spec: CameraSpec,
    frame: RgbdFrame,
}

impl Camera for StillCamera {
    fn name(&self) -> &str {
        &self.spec.name
    }
    fn spec(&self) -> CameraSpec {
        self.spec.clone()
    }
    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        std::thread::sleep(Duration::from_millis(20));
        Ok(Some(self.frame.clone()))
    }
}

#[test]
fn the_emergency_stop_halts_a_real_robot_run_and_the_follower_holds() {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();

    // The follower: the real driver over a pty to the emulated servos at the start pose.
    let mut rig = RigConfig::load(RIG_PATH).unwrap();
    rig.follower.bus.timeout = Duration::from_millis(40);
    let mut start = [0.0; JOINTS];
    start[..6].copy_from_slice(&START_POSE);
    start[6] = 1.0;
    let emu_config = EmulatorConfig {
        speed_ticks_per_s: 2000.0,
        ..Default::default()
    };
    let (_emu, port) =
        EmulatedBus::start(servos_for_arm(&rig.follower, &start), emu_config).unwrap();
    let arm = DynamixelArm::with_port(&rig.follower, port).unwrap();
    let limits = rig.follower.limits();
    let mut robot = ArmRobot::new(
        Box::new(arm),
        limits,
        Some(station.arms[0].follower.clone()),
    )
    .unwrap();

    // RGB-D frames of the simulated scene at the start pose, one per station camera.
    let world = SimWorld::new(station.clone(), Task::StackBlocks.layout(1));
    let mut render = StationCameras::new(&world).unwrap();
    let cams: Vec<Box<dyn Camera>> = station
        .cameras
        .iter()
        .enumerate()
        .map(|(c, cfg)| {
            Box::new(StillCamera {
                spec: CameraSpec {
                    name: cfg.name.clone(),
                    intrinsics: cfg.intrinsics,
                    body_id: false,
                },
                frame: render.render(&world, c).unwrap(),
            }) as Box<dyn Camera>
        })
        .collect();
    let mut frames = LiveFrames::start(&station, cams).unwrap();

    // The operator presses Q (emergency stop) after a moment.
    let (key_tx, key_rx) = crossbeam_channel::unbounded();
    let mut keys = KeyboardSource::from_keys(key_rx);
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(600));
        let _ = key_tx.send(b'Q');
    });
    let options = RunOptions {
        episodes: 3,
        max_steps: 100_000,
        execute: Some(2),
        ..RunOptions::default()
    };
    let outcomes = {
        let mut r = LoopRobot {
            robot: &mut robot,
            frames: &mut frames,
            events: Some(&mut keys),
            pacing: Pacing::RealTime,
            station: &station,
        };
        run_robot(
            &mut r,
            "stack the red block on the blue block",
            &policy,
            None,
            &options,
            |_| {},
        )
        .unwrap()
    };
    assert_eq!(outcomes.len(), 1, "the stop ends the whole run");
    let o = &outcomes[0];
    assert!(o.emergency_stop);
    assert!(!o.success, "nobody marked it a success");
    assert!(o.queries >= 1 && o.steps >= 1, "{o:?}");

    // The follower holds where it stopped, within its limits.
    std::thread::sleep(Duration::from_millis(300));
    let a = robot.read().unwrap().position;
    std::thread::sleep(Duration::from_millis(200));
    let b = robot.read().unwrap().position;
    for j in 0..JOINTS {
        assert!(
            (a[j] - b[j]).abs() < 0.01,
            "joint {j} still moving: {} → {}",
            a[j],
            b[j]
        );
        assert!(a[j] >= limits.lower[j] - 0.01 && a[j] <= limits.upper[j] + 0.01);
    }
}
