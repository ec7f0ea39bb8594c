//! Teleoperation through the real Dynamixel driver: a leader arm on one emulated bus drives a
//! follower arm on another, with the follower commands clamped to its limits and max step.

use std::time::Duration;

use geomvla_recorder::arm::{JOINTS, START_POSE};
use geomvla_recorder::dynamixel::{
    ArmConfig, DynamixelArm, EmulatedBus, EmulatorConfig, RigConfig, servos_for_arm,
};
use geomvla_recorder::leader::ArmLeader;
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::teleop::{ArmRobot, ControlLoop};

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
    let mut pose = [0.0; JOINTS];
    pose[..6].copy_from_slice(&START_POSE);
    pose[6] = 1.0;
    let (leader_emu, leader_arm) = connect(&rig.leader, &pose);
    let (follower_emu, follower_arm) = connect(&rig.follower, &pose);
    let limits = rig.follower.limits();
    let station = StationConfig::builtin_sim().unwrap();
    let mut gripper = station.arms[0].gripper;
    gripper.leader_open = rig.gripper.leader.open;
    gripper.leader_close = rig.gripper.leader.close;
    gripper.follower_open = rig.gripper.follower.open;
    gripper.follower_close = rig.gripper.follower.close;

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
