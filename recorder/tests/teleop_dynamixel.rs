//! Teleoperation through the real Dynamixel driver: a leader arm on one emulated bus drives a
//! follower arm on another, with the follower commands clamped to its limits and max step
//! (capped by the URDF's velocity limits), and a leader's NaN or infinite reading never
//! reaching the follower's servos.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use geomvla_recorder::devices::dynamixel::{
    ArmConfig, DynamixelArm, EmulatedBus, EmulatorConfig, RigConfig, servos_for_arm,
};
use geomvla_recorder::devices::leader::{
    ArmLeader, Leader, LeaderError, LeaderInput, LeaderOutput,
};
use geomvla_recorder::devices::robot::ArmRobot;
use geomvla_recorder::station::arm::{ARM_JOINTS, JOINT_NAMES, JOINTS, START_POSE};
use geomvla_recorder::station::{GripperCalibration, StationConfig};
use geomvla_recorder::teleop::ControlLoop;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const RIG_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/rig/aloha2_right.toml"
);

fn connect(config: &ArmConfig, pose: &[f64; JOINTS]) -> (EmulatedBus, DynamixelArm) {
    let mut config = config.clone();
    config.bus.timeout = Duration::from_millis(40);
    let servos = servos_for_arm(&config, pose);
    let emu_config = EmulatorConfig {
        speed_ticks_per_s: 4000.0,
        ..Default::default()
    };
    let (emu, port) = EmulatedBus::start(servos, emu_config).unwrap();
    let arm = DynamixelArm::with_port(&config, port).unwrap();
    (emu, arm)
}

#[test]
fn leader_drives_follower_within_limits_and_max_step() {
    let rig = RigConfig::load(RIG_PATH).unwrap();
    let (leader_emu, leader_arm) = connect(&rig.leader, &start_pose());
    let (follower_emu, follower_arm) = connect(&rig.follower, &start_pose());
    let limits = rig.follower.limits();
    let gripper = rig_gripper(&rig);

    let leader = ArmLeader::new(Box::new(leader_arm)).unwrap();
    let robot = ArmRobot::new(Box::new(follower_arm), limits, None).unwrap();
    assert!(
        !leader_emu.servo(1).unwrap().torque_enabled(),
        "leader torque must be off"
    );
    assert!(follower_emu.servo(1).unwrap().torque_enabled());
    let mut control = ControlLoop::new(Box::new(robot), Box::new(leader), gripper, 50.0);

    // The operator moves the leader: waist far (+1.0 rad), elbow beyond the follower's upper
    // limit (leader 1.9 rad, follower limit 1.6057), gripper fully open.
    let lj = &rig.leader.joints;
    let set = |joint: usize, angle: f64| {
        let t = lj[joint].calibration.radians_to_ticks(angle);
        leader_emu.with_servo(lj[joint].id, |s| s.set_present_position(t));
        if let Some(shadow) = lj[joint].shadow_id {
            leader_emu.with_servo(shadow, |s| s.set_present_position(t));
        }
    };
    set(0, 1.0);
    set(2, 1.9);
    set(6, rig.gripper.leader.open);

    let mut previous: Option<[f64; JOINTS]> = None;
    let mut last = None;
    for k in 0..30u64 {
        let rec = control.tick(k * 20_000_000, false).unwrap();
        let prev = previous.unwrap_or(rec.follower.position);
        for (i, (&c, &p)) in rec.command.iter().zip(&prev).enumerate() {
            assert!(
                (c - p).abs() <= limits.max_step[i] + 1e-9,
                "tick {k} joint {i}: step {} > {}",
                (c - p).abs(),
                limits.max_step[i]
            );
            assert!(c >= limits.lower[i] - 1e-9 && c <= limits.upper[i] + 1e-9);
        }
        // The leader is read through the driver: what the emulated encoder says.
        let leader = rec.leader.unwrap().position;
        assert!(
            (leader[0] - 1.0).abs() < 2e-3,
            "leader waist read {}",
            leader[0]
        );
        previous = Some(rec.command);
        last = Some(rec);
    }
    let last = last.unwrap();
    // Waist reaches the leader (0 → 1 rad in 0.1 rad steps), the elbow saturates at the
    // follower's limit, the gripper maps to the follower's open angle.
    assert!((last.command[0] - last.leader_target[0]).abs() < 1e-12);
    assert_eq!(last.command[2], limits.upper[2]);
    let open = rig.gripper.leader_to_follower(last.leader_target[6]);
    assert!((open - rig.gripper.follower.open).abs() < 3e-3, "{open}");
    assert!((last.command[6] - open.min(limits.upper[6])).abs() < 1e-12);
    // What the follower servos were told is the last command, in encoder ticks.
    let fj = &rig.follower.joints;
    for i in [0, 2] {
        let goal = follower_emu.servo(fj[i].id).unwrap().goal_position();
        let want = fj[i].calibration.radians_to_ticks(last.command[i]);
        assert!((goal - want).abs() <= 1, "joint {i}: goal {goal} vs {want}");
    }
}

fn start_pose() -> [f64; JOINTS] {
    let mut pose = [0.0; JOINTS];
    pose[..6].copy_from_slice(&START_POSE);
    pose[6] = 1.0;
    pose
}

fn rig_gripper(rig: &RigConfig) -> GripperCalibration {
    let station = StationConfig::builtin_sim().unwrap();
    let mut gripper = station.arms[0].gripper;
    gripper.leader_open = rig.gripper.leader.open;
    gripper.leader_close = rig.gripper.leader.close;
    gripper.follower_open = rig.gripper.follower.open;
    gripper.follower_close = rig.gripper.follower.close;
    gripper
}

/// The follower's Goal Position of every joint (primary servos), in ticks, once the
/// emulator has executed `packets` instruction packets (a sync write has no reply: the
/// driver does not wait for it).
fn goals(emu: &EmulatedBus, config: &ArmConfig, packets: u64) -> [i32; JOINTS] {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while emu.packets_received() < packets {
        assert!(std::time::Instant::now() < deadline, "the emulator stalled");
        std::thread::sleep(Duration::from_micros(200));
    }
    std::array::from_fn(|i| emu.servo(config.joints[i].id).unwrap().goal_position())
}

/// A leader whose readings are a seeded random walk from the start pose, with a NaN or an
/// infinity in one joint at random ticks (a broken cable, a bad conversion upstream).
struct GlitchyLeader {
    rng: ChaCha8Rng,
    pose: [f64; JOINTS],
}

impl Leader for GlitchyLeader {
    fn name(&self) -> &str {
        "glitchy"
    }
    fn read(&mut self, _input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        for q in &mut self.pose {
            *q += self.rng.random_range(-0.08..0.08);
        }
        let mut target = self.pose;
        if self.rng.random_bool(0.3) {
            let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
            target[self.rng.random_range(0..JOINTS)] = bad[self.rng.random_range(0..3)];
        }
        Ok(LeaderOutput {
            target,
            state: None,
            done: false,
        })
    }
}

/// A leader reading with a NaN or infinite joint is rejected as a whole: the follower's goal
/// positions on the bus stay where they were (the last command is sent again), the tick
/// says why, and the next good reading moves the follower on within its limits and step.
#[test]
fn a_nan_or_infinite_leader_reading_never_becomes_a_goal_position() {
    let rig = RigConfig::load(RIG_PATH).unwrap();
    let (follower_emu, follower_arm) = connect(&rig.follower, &start_pose());
    let limits = rig.follower.limits();
    let robot = ArmRobot::new(Box::new(follower_arm), limits, None).unwrap();
    let leader = GlitchyLeader {
        rng: ChaCha8Rng::seed_from_u64(17),
        pose: start_pose(),
    };
    let mut control = ControlLoop::new(Box::new(robot), Box::new(leader), rig_gripper(&rig), 50.0);
    let fj = &rig.follower.joints;
    let in_limits = |g: &[i32; JOINTS]| {
        (0..JOINTS).all(|i| {
            let (a, b) = (
                fj[i].calibration.radians_to_ticks(limits.lower[i]),
                fj[i].calibration.radians_to_ticks(limits.upper[i]),
            );
            (a.min(b)..=a.max(b)).contains(&g[i])
        })
    };
    let mut goal = goals(&follower_emu, &rig.follower, 0);
    let mut previous: Option<[f64; JOINTS]> = None;
    let (mut rejected, mut moved) = (0, 0);
    for k in 0..120u64 {
        let packets = follower_emu.packets_received();
        let rec = control.tick(k * 20_000_000, false).unwrap();
        let prev = previous.unwrap_or(rec.follower.position);
        // The tick's read and its command.
        let now = goals(&follower_emu, &rig.follower, packets + 2);
        assert!(in_limits(&now), "tick {k}: goal {now:?} outside the limits");
        let bad = rec.leader_target.iter().position(|v| !v.is_finite());
        if let Some(j) = bad {
            let why = rec
                .rejected
                .as_deref()
                .unwrap_or_else(|| panic!("tick {k}: leader {:?} not rejected", rec.leader_target));
            assert!(
                why.contains(JOINT_NAMES[j]) && why.contains("non-finite"),
                "tick {k}: {why}"
            );
            assert_eq!(rec.command, prev, "tick {k}: the follower must hold");
            assert_eq!(
                now, goal,
                "tick {k}: a goal position changed on a rejected reading"
            );
            rejected += 1;
        } else {
            assert_eq!(rec.rejected, None, "tick {k}");
            moved += usize::from(now != goal);
        }
        for (i, (&c, &p)) in rec.command.iter().zip(&prev).enumerate() {
            assert!(c.is_finite(), "tick {k} joint {i}: {c}");
            assert!(
                (c - p).abs() <= limits.max_step[i] + 1e-9,
                "tick {k} joint {i}"
            );
            assert!(c >= limits.lower[i] - 1e-9 && c <= limits.upper[i] + 1e-9);
        }
        goal = now;
        previous = Some(rec.command);
    }
    // The glitches were there, and the good readings between them did drive the follower.
    assert!(
        rejected >= 20 && moved >= 20,
        "{rejected} rejected, {moved} moved"
    );
}

/// The rig's `max_step` (0.1 rad per tick, 5 rad/s at 50 Hz) is above the ViperX URDF's
/// 3.14 rad/s: with the kinematic model known, a leader far away drives the follower at
/// one control period of the URDF velocity per tick, not faster.
#[test]
fn the_followers_step_is_capped_at_its_urdf_velocity_limit() {
    let rig = RigConfig::load(RIG_PATH).unwrap();
    let (leader_emu, leader_arm) = connect(&rig.leader, &start_pose());
    let (follower_emu, follower_arm) = connect(&rig.follower, &start_pose());
    let limits = rig.follower.limits();
    let model = StationConfig::builtin_sim().unwrap().arms[0]
        .follower
        .clone();
    let velocity = model.arm_velocity_limits();
    let hz = 50.0;
    let robot = ArmRobot::new(Box::new(follower_arm), limits, Some(model)).unwrap();
    let leader = ArmLeader::new(Box::new(leader_arm)).unwrap();
    let mut control = ControlLoop::new(Box::new(robot), Box::new(leader), rig_gripper(&rig), hz);
    // The operator swings the leader's waist to +1 rad and the wrist to +1.5 rad at once.
    let lj = &rig.leader.joints;
    for (joint, angle) in [(0, 1.0), (4, 1.5)] {
        let t = lj[joint].calibration.radians_to_ticks(angle);
        leader_emu.with_servo(lj[joint].id, |s| s.set_present_position(t));
    }
    let mut previous: Option<[f64; JOINTS]> = None;
    let mut fastest = [0.0f64; ARM_JOINTS];
    let mut last = None;
    let mut packets = 0;
    for k in 0..40u64 {
        // Each tick is one read and one command.
        packets = follower_emu.packets_received() + 2;
        let rec = control.tick(k * 20_000_000, false).unwrap();
        let prev = previous.unwrap_or(rec.follower.position);
        for i in 0..ARM_JOINTS {
            let step = (rec.command[i] - prev[i]).abs();
            assert!(
                step <= velocity[i] / hz + 1e-9,
                "tick {k} joint {i}: {step} rad in one tick is {} rad/s, above the URDF's {}",
                step * hz,
                velocity[i]
            );
            fastest[i] = fastest[i].max(step);
        }
        previous = Some(rec.command);
        last = Some(rec);
    }
    // Both joints moved at the velocity limit (well under the rig's 0.1 rad per tick) and
    // arrived; the servos were told so.
    for i in [0, 4] {
        assert!(
            (fastest[i] - velocity[i] / hz).abs() < 1e-9,
            "joint {i}: {}",
            fastest[i]
        );
        assert!(fastest[i] < limits.max_step[i] - 0.01);
    }
    let last = last.unwrap();
    assert!((last.command[0] - 1.0).abs() < 2e-3, "{}", last.command[0]);
    assert!((last.command[4] - 1.5).abs() < 2e-3, "{}", last.command[4]);
    let fj = &rig.follower.joints;
    let goal = goals(&follower_emu, &rig.follower, packets)[0];
    assert_eq!(goal, fj[0].calibration.radians_to_ticks(last.command[0]));
}
