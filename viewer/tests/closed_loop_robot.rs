//! The real-robot closed loop against the real Dynamixel driver on an emulated ALOHA2
//! follower, with live cameras on their own threads: the emergency-stop key halts the run and
//! the follower holds (or, when the hold cannot be sent, gets the rig's failure action), a
//! policy's NaN actions never become goal positions, no command is faster than the URDF's
//! velocity limits, and a camera that stops ends the run with the follower holding.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod fixture;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use fixture::*;
use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::cameras::{Camera, CameraError};
use geomvla_recorder::devices::dynamixel::{
    ArmConfig, DynamixelArm, EmulatedBus, EmulatorConfig, FailurePolicy, RigConfig, servos_for_arm,
};
use geomvla_recorder::devices::robot::{ArmRobot, Robot};
use geomvla_recorder::episode::CameraSpec;
use geomvla_recorder::lifecycle::{EventSource, LifecycleEvent};
use geomvla_recorder::sim::{SimWorld, StationCameras, Task};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::arm::{
    ARM_JOINTS, ArmError, FailSafeAction, JOINTS, JointLimits, JointState, START_POSE,
};
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_viewer::runtime::closed_loop::{
    EpisodeOutcome, LiveFrames, LoopRobot, RunOptions, run_robot,
};
use geomvla_viewer::runtime::runner::PolicyRunner;
use nalgebra::Isometry3;

const RIG_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/rig/aloha2_right.toml"
);

/// How a camera's stream ends.
#[derive(Clone, Copy, Debug, PartialEq)]
enum CameraEnd {
    /// It never does.
    Never,
    /// After this many frames every capture fails.
    FailsAfter(usize),
    /// After this many frames the next capture blocks for 2 s, then the stream closes.
    StallsAfter(usize),
}

/// A camera that delivers the same RGB-D frame at 50 fps (a stand-in for an RGB-D sensor).
struct StillCamera {
    spec: CameraSpec,
    frame: RgbdFrame,
    end: CameraEnd,
    delivered: usize,
}

impl Camera for StillCamera {
    fn name(&self) -> &str {
        &self.spec.name
    }
    fn spec(&self) -> CameraSpec {
        self.spec.clone()
    }
    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        match self.end {
            CameraEnd::FailsAfter(n) if self.delivered >= n => {
                return Err(CameraError::Capture {
                    camera: self.spec.name.clone(),
                    message: "injected: USB transfer error".into(),
                });
            }
            CameraEnd::StallsAfter(n) if self.delivered >= n => {
                std::thread::sleep(Duration::from_secs(2));
                return Ok(None);
            }
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(20));
        self.delivered += 1;
        Ok(Some(self.frame.clone()))
    }
}

/// Live cameras showing the simulated scene at the start pose, one per station camera.
fn live_frames(station: &StationConfig) -> LiveFrames {
    live_frames_ending(station, "", CameraEnd::Never)
}

/// Like [`live_frames`], with camera `name`'s stream ending as `end`.
fn live_frames_ending(station: &StationConfig, name: &str, end: CameraEnd) -> LiveFrames {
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
                end: if cfg.name == name {
                    end
                } else {
                    CameraEnd::Never
                },
                delivered: 0,
            }) as Box<dyn Camera>
        })
        .collect();
    LiveFrames::start(station, cams).unwrap()
}

/// What the test breaks once the emergency stop is pressed.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Breaks {
    Nothing,
    /// Every read fails (the follower's bus died at the stop).
    Reads,
    /// Every command fails.
    Commands,
}

/// The follower as the closed loop sees it: the real driver on the emulated bus, with every
/// command it is sent recorded, and failures injected after the stop.
struct Probe {
    inner: ArmRobot,
    commands: Vec<[f64; JOINTS]>,
    broken: Arc<AtomicBool>,
    breaks: Breaks,
}

impl Probe {
    fn injected(&self, what: Breaks) -> Result<(), ArmError> {
        if self.breaks == what && self.broken.load(Ordering::SeqCst) {
            return Err(ArmError::Communication {
                arm: self.inner.arm_name().to_string(),
                message: "injected: no status packet".into(),
            });
        }
        Ok(())
    }
}

impl Robot for Probe {
    fn arm_name(&self) -> &str {
        self.inner.arm_name()
    }
    fn limits(&self) -> JointLimits {
        self.inner.limits()
    }
    fn velocity_limits(&self) -> Option<[f64; JOINTS]> {
        self.inner.velocity_limits()
    }
    fn read(&mut self) -> Result<JointState, ArmError> {
        self.injected(Breaks::Reads)?;
        self.inner.read()
    }
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError> {
        self.injected(Breaks::Commands)?;
        self.commands.push(*target);
        self.inner.command(target)
    }
    fn ee_pose(&self, state: &JointState) -> Option<Isometry3<f64>> {
        self.inner.ee_pose(state)
    }
    fn fail_safe(&mut self) -> Result<FailSafeAction, ArmError> {
        self.inner.fail_safe()
    }
}

/// The operator: presses the emergency stop at the `at`-th poll of the keys (the loop polls
/// before each query and before each executed step), which is when `broken` is set.
struct StopAt {
    at: usize,
    polls: usize,
    broken: Arc<AtomicBool>,
}

impl EventSource for StopAt {
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        self.polls += 1;
        if self.polls == self.at {
            self.broken.store(true, Ordering::SeqCst);
            vec![LifecycleEvent::Stop]
        } else {
            Vec::new()
        }
    }
}

fn start_pose() -> [f64; JOINTS] {
    let mut start = [0.0; JOINTS];
    start[..6].copy_from_slice(&START_POSE);
    start[6] = 1.0;
    start
}

/// The follower of the rig (with `policy` on a bus failure) on an emulated bus whose servos
/// move at `speed` ticks/s (0: they never move, the follower lags every command).
fn follower(
    station: &StationConfig,
    policy: FailurePolicy,
    speed: f64,
    breaks: Breaks,
) -> (EmulatedBus, ArmConfig, Probe) {
    let mut rig = RigConfig::load(RIG_PATH).unwrap();
    rig.follower.bus.timeout = Duration::from_millis(40);
    rig.follower.failure_policy = policy;
    let emu_config = EmulatorConfig {
        speed_ticks_per_s: speed,
        ..Default::default()
    };
    let (emu, port) =
        EmulatedBus::start(servos_for_arm(&rig.follower, &start_pose()), emu_config).unwrap();
    let arm = DynamixelArm::with_port(&rig.follower, port).unwrap();
    let inner = ArmRobot::new(
        Box::new(arm),
        rig.follower.limits(),
        Some(station.arms[0].follower.clone()),
    )
    .unwrap();
    let probe = Probe {
        inner,
        commands: Vec::new(),
        broken: Arc::new(AtomicBool::new(false)),
        breaks,
    };
    (emu, rig.follower, probe)
}

/// Runs `policy` on `probe` until the operator's emergency stop at the 6th poll of the keys
/// (after two queries and three steps).
fn run_until_stop(
    station: &StationConfig,
    policy: &PolicyRunner,
    probe: &mut Probe,
) -> Vec<EpisodeOutcome> {
    let mut frames = live_frames(station);
    let mut keys = StopAt {
        at: 6,
        polls: 0,
        broken: probe.broken.clone(),
    };
    let options = RunOptions {
        episodes: 3,
        max_steps: 100_000,
        execute: Some(2),
        ..RunOptions::default()
    };
    let mut r = LoopRobot {
        robot: probe,
        frames: &mut frames,
        events: Some(&mut keys),
        pacing: Pacing::RealTime,
        station,
    };
    run_robot(
        &mut r,
        "stack the red block on the blue block",
        policy,
        None,
        &options,
        |_| {},
    )
    .unwrap()
}

/// Goal and present positions (ticks) of the joints' primary servos.
fn servo_ticks(emu: &EmulatedBus, config: &ArmConfig) -> ([i32; JOINTS], [i32; JOINTS]) {
    let s: Vec<_> = config
        .joints
        .iter()
        .map(|j| emu.servo(j.id).unwrap())
        .collect();
    (
        std::array::from_fn(|i| s[i].goal_position()),
        std::array::from_fn(|i| s[i].present_position()),
    )
}

fn ticks(config: &ArmConfig, q: &[f64; JOINTS]) -> [i32; JOINTS] {
    std::array::from_fn(|i| config.joints[i].calibration.radians_to_ticks(q[i]))
}

fn in_limits(config: &ArmConfig, goal: &[i32; JOINTS]) -> bool {
    config.joints.iter().zip(goal).all(|(j, &g)| {
        let (a, b) = (
            j.calibration.radians_to_ticks(j.lower),
            j.calibration.radians_to_ticks(j.upper),
        );
        (a.min(b)..=a.max(b)).contains(&g)
    })
}

/// The servos stand still (speed 0) while the policy commands them away, so without a hold
/// their goals would stay at the last command: the stop must set every goal to where the
/// follower is.
#[test]
fn the_emergency_stop_halts_a_real_robot_run_and_the_follower_holds() {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();
    let (emu, config, mut probe) = follower(&station, FailurePolicy::Hold, 0.0, Breaks::Nothing);
    let outcomes = run_until_stop(&station, &policy, &mut probe);
    assert_eq!(outcomes.len(), 1, "the stop ends the whole run");
    let o = &outcomes[0];
    assert!(o.emergency_stop);
    assert!(!o.success, "nobody marked it a success");
    assert_eq!((o.queries, o.steps), (2, 3), "{o:?}");
    assert_eq!(
        o.stop_action.as_deref(),
        Some("held at its present position")
    );

    // The policy's last command had the goals elsewhere; the hold brought them back to
    // where the follower stands (within its limits).
    let n = probe.commands.len();
    assert_eq!(n, o.steps + 1, "three steps and the hold");
    // A read is answered after every earlier packet ran (the hold's write has no reply).
    probe.inner.read().unwrap();
    let (goal, present) = servo_ticks(&emu, &config);
    assert_ne!(
        ticks(&config, &probe.commands[n - 2]),
        present,
        "the test needs a last command away from the follower"
    );
    assert_eq!(goal, present, "the goals are not where the follower stands");
    assert!(in_limits(&config, &goal), "{goal:?}");

    // Every step was within one control period of the URDF's velocity limits (3.14 rad/s,
    // 0.0628 rad at 50 Hz), below the rig's max_step of 0.1 rad, and some step used it all.
    let velocity = station.arms[0].follower.arm_velocity_limits();
    let cap: [f64; ARM_JOINTS] = std::array::from_fn(|i| velocity[i] / station.control_hz);
    let mut prev = ticks_to_radians(&config, &present);
    let mut at_cap = false;
    for c in &probe.commands[..n - 1] {
        for i in 0..ARM_JOINTS {
            let step = (c[i] - prev[i]).abs();
            assert!(step <= cap[i] + 1e-9, "joint {i}: {step} rad in one tick");
            at_cap |= step > cap[i] - 1e-9;
        }
        prev = *c;
    }
    assert!(at_cap, "no step reached the velocity limit");
}

fn ticks_to_radians(config: &ArmConfig, t: &[i32; JOINTS]) -> [f64; JOINTS] {
    std::array::from_fn(|i| config.joints[i].calibration.ticks_to_radians(t[i]))
}

/// The follower cannot be read at the stop: the stop does not claim a hold, the rig's
/// failure action (here torque off) runs and the outcome says so.
#[test]
fn when_the_follower_cannot_be_read_at_the_stop_the_rigs_failure_action_runs() {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();
    let (emu, config, mut probe) = follower(&station, FailurePolicy::TorqueOff, 0.0, Breaks::Reads);
    let outcomes = run_until_stop(&station, &policy, &mut probe);
    let o = &outcomes[0];
    assert!(o.emergency_stop);
    probe.inner.read().unwrap();
    for id in config.servo_ids() {
        assert!(
            !emu.servo(id).unwrap().torque_enabled(),
            "servo {id} still has torque"
        );
    }
    let action = o.stop_action.as_deref().unwrap();
    assert!(
        action.contains("could not be read")
            && action.ends_with("failure action: torque switched off"),
        "{action}"
    );
}

/// The hold command fails at the stop: the rig's failure action (here hold, which the driver
/// sends itself from a fresh read) sets the goals to where the follower stands.
#[test]
fn when_the_hold_command_fails_at_the_stop_the_rigs_failure_action_holds() {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();
    let (emu, config, mut probe) = follower(&station, FailurePolicy::Hold, 0.0, Breaks::Commands);
    let outcomes = run_until_stop(&station, &policy, &mut probe);
    let o = &outcomes[0];
    assert!(o.emergency_stop);
    let last = *probe.commands.last().unwrap();
    probe.inner.read().unwrap();
    let (goal, present) = servo_ticks(&emu, &config);
    assert_ne!(
        ticks(&config, &last),
        present,
        "the test needs a last command away from the follower"
    );
    assert_eq!(goal, present, "the goals are not where the follower stands");
    assert!(emu.servo(1).unwrap().torque_enabled());
    let action = o.stop_action.as_deref().unwrap();
    assert!(
        action.contains("the hold command failed")
            && action.ends_with("failure action: held at its present position"),
        "{action}"
    );
}

/// A copy of the tiny checkpoint whose tensor `name` is all NaN.
fn poisoned_checkpoint(dir: &Path, name: &str) -> PathBuf {
    let ckpt = tiny_checkpoint(dir);
    let path = ckpt.join(geomvla_viewer::model::checkpoint::WEIGHTS_FILE);
    let mut tensors = candle_core::safetensors::load(&path, &candle_core::Device::Cpu).unwrap();
    let t = tensors
        .get(name)
        .unwrap_or_else(|| panic!("no tensor {name}"));
    let nan = candle_core::Tensor::full(f32::NAN, t.shape(), t.device())
        .unwrap()
        .to_dtype(t.dtype())
        .unwrap();
    tensors.insert(name.to_string(), nan);
    candle_core::safetensors::save(&tensors, &path).unwrap();
    ckpt
}

/// A policy whose gripper output, or whose whole chunk (pose and gripper), is NaN: the first
/// step ends the episode saying why, the follower is told to hold its last safe target, and
/// its goal positions on the bus never change — although the servos would follow any goal.
#[test]
fn nan_actions_never_reach_the_followers_goal_positions() {
    let station = small_station();
    for (tensor, what) in [
        (
            "action.head_gripper.bias",
            "non-finite gripper openness NaN",
        ),
        (
            "action.head_translation.bias",
            "non-finite end-effector pose",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let policy = PolicyRunner::load(poisoned_checkpoint(dir.path(), tensor)).unwrap();
        let (emu, config, mut probe) =
            follower(&station, FailurePolicy::Hold, 2000.0, Breaks::Nothing);
        let start = servo_ticks(&emu, &config).0;
        let start_q = probe.inner.read().unwrap().position;
        let mut frames = live_frames(&station);
        let options = RunOptions {
            episodes: 1,
            max_steps: 40,
            execute: Some(4),
            ..RunOptions::default()
        };
        // Watch the goal positions while the loop runs.
        let done = AtomicBool::new(false);
        let (outcomes, seen) = std::thread::scope(|s| {
            let watcher = s.spawn(|| {
                let mut seen = Vec::new();
                while !done.load(Ordering::SeqCst) {
                    seen.push(servo_ticks(&emu, &config).0);
                    std::thread::sleep(Duration::from_millis(1));
                }
                seen
            });
            let mut r = LoopRobot {
                robot: &mut probe,
                frames: &mut frames,
                events: None,
                pacing: Pacing::Simulated,
                station: &station,
            };
            let outcomes = run_robot(&mut r, "stack", &policy, None, &options, |_| {});
            done.store(true, Ordering::SeqCst);
            (outcomes.unwrap(), watcher.join().unwrap())
        });
        let o = &outcomes[0];
        let aborted = o
            .aborted
            .as_deref()
            .unwrap_or_else(|| panic!("{tensor}: {o:?}"));
        assert!(aborted.contains(what), "{tensor}: {aborted}");
        assert!(aborted.contains("holds its last target"), "{aborted}");
        assert_eq!(o.steps, 0, "{tensor}");
        assert!(!o.emergency_stop);
        // The only command was the hold, at the follower's own position.
        assert_eq!(probe.commands, vec![start_q], "{tensor}");
        // A read is answered after every earlier packet ran: the hold has landed. No goal
        // ever moved.
        probe.inner.read().unwrap();
        assert!(!seen.is_empty());
        for g in seen.iter().chain([&servo_ticks(&emu, &config).0]) {
            assert_eq!(*g, start, "{tensor}: a goal position changed");
        }
    }
}

/// A camera that fails or stalls mid-run: the next query does not pair its old frame with the
/// follower's present pose. The run ends with an error naming the camera and why, the
/// follower is told to hold its last target, and no policy step follows.
#[test]
fn a_camera_that_stops_delivering_holds_the_follower_and_ends_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();
    let camera = station.cameras[1].name.clone();
    for (end, why) in [
        (CameraEnd::FailsAfter(10), "capture failed"),
        (CameraEnd::StallsAfter(10), "over the 100 ms bound"),
    ] {
        let (_emu, _config, mut probe) =
            follower(&station, FailurePolicy::Hold, 2000.0, Breaks::Nothing);
        let mut frames =
            live_frames_ending(&station, &camera, end).with_max_age(Duration::from_millis(100));
        let options = RunOptions {
            episodes: 1,
            // 8 s at 50 Hz: far longer than the camera lives.
            max_steps: 400,
            execute: Some(2),
            ..RunOptions::default()
        };
        let mut r = LoopRobot {
            robot: &mut probe,
            frames: &mut frames,
            events: None,
            pacing: Pacing::RealTime,
            station: &station,
        };
        let err = run_robot(&mut r, "stack", &policy, None, &options, |_| {})
            .err()
            .unwrap_or_else(|| panic!("{end:?}: the run went on with a stale `{camera}` frame"));
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("camera `{camera}`")) && msg.contains(why),
            "{end:?}: {msg}"
        );
        // The last command repeats the one before it: the hold.
        let n = probe.commands.len();
        assert!(n >= 2, "{end:?}: {n} commands");
        assert_eq!(probe.commands[n - 1], probe.commands[n - 2], "{end:?}");
        assert!(
            n < 100,
            "{end:?}: {n} commands, the loop ran long past the camera"
        );
    }
}
