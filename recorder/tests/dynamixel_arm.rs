//! `DynamixelArm` (the real driver) against the emulated ALOHA2 arm over a pty: setup,
//! state, commands, limits, the servos' own velocity limit, shadow servos and the failure policy.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use geomvla_assets::VX300S_URDF;
use geomvla_recorder::devices::dynamixel::control_table as ct;
use geomvla_recorder::devices::dynamixel::units::RAD_PER_TICK;
use geomvla_recorder::devices::dynamixel::{
    ArmConfig, DynamixelArm, EmulatedBus, EmulatorConfig, FailurePolicy, RigConfig, SafetyOutcome,
    ServoFaults, servos_for_arm,
};
use geomvla_recorder::station::arm::{Arm, ArmError, JOINTS, START_POSE};
use geomvla_recorder::station::kinematics::ArmModel;

const RIG_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/rig/aloha2_right.toml"
);

fn rig() -> RigConfig {
    RigConfig::load(RIG_PATH).unwrap()
}

fn start_pose() -> [f64; JOINTS] {
    let mut q = [0.0; JOINTS];
    q[..6].copy_from_slice(&START_POSE);
    q[6] = 1.0;
    q
}

/// Connects the real driver to an emulated arm. The timeout is raised from the rig's 10 ms
/// so that a loaded test machine does not add retries.
fn connect(config: &ArmConfig, speed: f64) -> (EmulatedBus, DynamixelArm) {
    let mut config = config.clone();
    config.bus.timeout = Duration::from_millis(40);
    let config = &config;
    let servos = servos_for_arm(config, &start_pose());
    let emu_config = EmulatorConfig {
        speed_ticks_per_s: speed,
        ..Default::default()
    };
    let (emu, port) = EmulatedBus::start(servos, emu_config).unwrap();
    let arm = DynamixelArm::with_port(config, port).unwrap();
    (emu, arm)
}

fn assert_close(a: &[f64; JOINTS], b: &[f64; JOINTS], tol: f64) {
    for i in 0..JOINTS {
        assert!(
            (a[i] - b[i]).abs() <= tol,
            "joint {i}: {} vs {}",
            a[i],
            b[i]
        );
    }
}

#[test]
fn setup_writes_modes_shadows_and_current_limit() {
    let (emu, arm) = connect(&rig().follower, 2000.0);
    assert_eq!(arm.name(), "follower_right");
    for (shadow, primary) in [(3, 2), (5, 4)] {
        let s = emu.servo(shadow).unwrap();
        assert_eq!(s.get(ct::SECONDARY_ID), primary);
        assert_eq!(s.get(ct::DRIVE_MODE) & 1, 1);
    }
    assert_eq!(emu.servo(2).unwrap().get(ct::SECONDARY_ID), 255);
    for id in 1..=8 {
        let s = emu.servo(id).unwrap();
        assert_eq!(s.get(ct::OPERATING_MODE), 3, "servo {id}");
        assert_eq!(s.get(ct::RETURN_DELAY_TIME), 0, "servo {id}");
        assert!(!s.torque_enabled());
    }
    // The servos' own velocity limit (Profile Velocity, 0.229 rev/min per unit) is set on
    // every arm servo, shadows included, at or below the URDF's joint velocity limits.
    let urdf = ArmModel::from_urdf_str(VX300S_URDF, "vx300s.urdf").unwrap();
    let velocity = urdf.arm_velocity_limits();
    for (id, joint) in [
        (1, 0),
        (2, 1),
        (3, 1),
        (4, 2),
        (5, 2),
        (6, 3),
        (7, 4),
        (8, 5),
    ] {
        let units = emu.servo(id).unwrap().get(ct::PROFILE_VELOCITY);
        let rad_s = f64::from(units) * 0.229 * std::f64::consts::TAU / 60.0;
        assert!(
            units > 0 && rad_s <= velocity[joint],
            "servo {id}: profile velocity {units} = {rad_s:.3} rad/s, URDF {}",
            velocity[joint]
        );
    }
    let gripper = emu.servo(9).unwrap();
    assert_eq!(gripper.get(ct::OPERATING_MODE), 5);
    assert_eq!(gripper.get(ct::CURRENT_LIMIT), 300);
    assert_eq!(gripper.get(ct::GOAL_CURRENT), 300);
}

#[test]
fn read_state_is_one_sync_read_of_all_nine_servos() {
    let (emu, mut arm) = connect(&rig().follower, 2000.0);
    let before = emu.packets_received();
    let state = arm.read_state().unwrap();
    assert_eq!(emu.packets_received() - before, 1);
    assert_close(&state.position, &start_pose(), RAD_PER_TICK / 2.0);
    assert_eq!(state.velocity, [0.0; JOINTS]);
    assert_eq!(state.effort, [0.0; JOINTS]);
}

#[test]
fn commands_move_the_arm_and_shadows_follow() {
    let (emu, mut arm) = connect(&rig().follower, 4000.0);
    arm.set_torque(true).unwrap();
    for id in 1..=9 {
        assert!(emu.servo(id).unwrap().torque_enabled(), "servo {id}");
    }
    let mut target = start_pose();
    target[0] = 0.3;
    target[1] = -0.5;
    target[2] = 0.9;
    target[6] = 1.4;
    let before = emu.packets_received();
    arm.command(&target).unwrap();
    let state = (0..100)
        .find_map(|_| {
            std::thread::sleep(Duration::from_millis(10));
            let s = arm.read_state().unwrap();
            let there = (0..JOINTS).all(|i| (s.position[i] - target[i]).abs() <= RAD_PER_TICK);
            there.then_some(s)
        })
        .expect("arm reached the target");
    assert_close(&state.position, &target, RAD_PER_TICK / 2.0);
    // One sync write for the command, then only reads.
    assert!(emu.packets_received() > before);
    let shoulder = emu.servo(2).unwrap();
    let shadow = emu.servo(3).unwrap();
    assert_eq!(shadow.goal_position(), shoulder.goal_position());
    assert_eq!(
        emu.servo(5).unwrap().goal_position(),
        emu.servo(4).unwrap().goal_position()
    );
    assert_eq!(shadow.present_position(), shoulder.present_position());
}

#[test]
fn out_of_limit_targets_are_clamped_and_non_finite_ones_refused() {
    let config = rig().follower;
    let (emu, mut arm) = connect(&config, 2000.0);
    let mut target = start_pose();
    target[2] = 10.0;
    target[4] = -10.0;
    arm.command(&target).unwrap();
    arm.read_state().unwrap(); // the sync write is on the line before this reply
    let elbow = &config.joints[2];
    let wrist = &config.joints[4];
    assert_eq!(
        emu.servo(4).unwrap().goal_position(),
        elbow.calibration.radians_to_ticks(elbow.upper)
    );
    assert_eq!(
        emu.servo(7).unwrap().goal_position(),
        wrist.calibration.radians_to_ticks(wrist.lower)
    );
    let goal_before = emu.servo(1).unwrap().goal_position();
    target[0] = f64::NAN;
    let err = arm.command(&target).unwrap_err();
    assert!(matches!(err, ArmError::Fault { .. }), "{err}");
    assert!(err.to_string().contains("waist"), "{err}");
    arm.read_state().unwrap();
    assert_eq!(emu.servo(1).unwrap().goal_position(), goal_before);
}

#[test]
fn dead_servo_with_hold_policy_stops_the_arm_where_it_is() {
    let config = rig().follower;
    assert_eq!(config.failure_policy, FailurePolicy::Hold);
    // Slow servos so the arm is still moving when the elbow dies.
    let (emu, mut arm) = connect(&config, 200.0);
    arm.set_torque(true).unwrap();
    let mut target = start_pose();
    target[0] = 2.0;
    arm.command(&target).unwrap();
    std::thread::sleep(Duration::from_millis(30));
    arm.read_state().unwrap();
    emu.set_faults(
        4,
        ServoFaults {
            silent: true,
            ..Default::default()
        },
    );
    let err = arm.read_state().unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, ArmError::Communication { .. }), "{text}");
    assert!(
        text.contains("4 (elbow)") && text.contains("held"),
        "{text}"
    );
    assert_eq!(arm.last_safety_action(), Some(&SafetyOutcome::Held));
    arm.bus_mut().ping(1).unwrap(); // the hold sync write has been executed
    let target_ticks = config.joints[0].calibration.radians_to_ticks(target[0]);
    let waist = emu.servo(1).unwrap();
    assert!(waist.torque_enabled());
    assert!(
        target_ticks - waist.goal_position() > 1000,
        "still heading for the target"
    );
    // It stops: after 50 ms more it is still within a few ticks of the held goal.
    std::thread::sleep(Duration::from_millis(50));
    let waist = emu.servo(1).unwrap();
    assert!((waist.present_position() - waist.goal_position()).abs() <= 5);
    // Every reachable servo holds, the elbow's living shadow (5) included.
    for id in [2, 3, 5, 6, 7, 8, 9] {
        let s = emu.servo(id).unwrap();
        assert!(
            (s.goal_position() - s.present_position()).abs() <= 5,
            "servo {id}"
        );
    }
}

#[test]
fn dead_servo_with_torque_off_policy_switches_every_reachable_servo_off() {
    let mut config = rig().follower;
    config.failure_policy = FailurePolicy::TorqueOff;
    let (emu, mut arm) = connect(&config, 2000.0);
    arm.set_torque(true).unwrap();
    arm.read_state().unwrap();
    emu.set_faults(
        9,
        ServoFaults {
            silent: true,
            ..Default::default()
        },
    );
    let before = emu.packets_received();
    let err = arm.read_state().unwrap_err();
    arm.bus_mut().ping(1).unwrap(); // the broadcast torque-off has been executed
    // Bounded: the first attempt, `retries` more, the broadcast torque-off, the ping.
    assert_eq!(
        emu.packets_received() - before,
        u64::from(config.bus.retries) + 3
    );
    assert!(
        err.to_string().contains("9 (gripper)") && err.to_string().contains("torque switched off")
    );
    assert_eq!(arm.last_safety_action(), Some(&SafetyOutcome::TorqueOff));
    for id in 1..=8 {
        assert!(!emu.servo(id).unwrap().torque_enabled(), "servo {id}");
    }
}

#[test]
fn corrupt_replies_within_the_retry_bound_are_invisible_to_the_arm() {
    let (emu, mut arm) = connect(&rig().follower, 2000.0);
    emu.set_faults(
        6,
        ServoFaults {
            corrupt_replies: 2,
            ..Default::default()
        },
    );
    let state = arm.read_state().unwrap();
    assert_close(&state.position, &start_pose(), RAD_PER_TICK / 2.0);
    assert_eq!(arm.last_safety_action(), None);
}

#[test]
fn hardware_error_is_a_fault_naming_the_joint_and_the_cause() {
    let (emu, mut arm) = connect(&rig().follower, 2000.0);
    arm.set_torque(true).unwrap();
    emu.with_servo(9, |s| s.raise_hardware_error(0x20)).unwrap();
    let err = arm.read_state().unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, ArmError::Fault { .. }), "{text}");
    assert!(
        text.contains("9 (gripper)") && text.contains("overload"),
        "{text}"
    );
    // Torque-on is refused by the faulted servo and reported.
    let err = arm.set_torque(true).unwrap_err();
    assert!(err.to_string().contains("9 (gripper)"), "{err}");
}

#[test]
fn missing_servo_at_connect_is_a_clear_error() {
    let config = rig().follower;
    let mut servos = servos_for_arm(&config, &start_pose());
    servos.retain(|s| s.id() != 5);
    let (_emu, port) = EmulatedBus::start(servos, EmulatorConfig::default()).unwrap();
    let err = DynamixelArm::with_port(&config, port).unwrap_err();
    assert!(err.to_string().contains("5 (elbow shadow)"), "{err}");
}

#[test]
fn leader_moved_by_hand_maps_to_the_follower_gripper() {
    let rig = rig();
    let (emu, mut leader) = connect(&rig.leader, 2000.0);
    let grip = &rig.leader.joints[6];
    let waist = &rig.leader.joints[0];
    emu.with_servo(1, |s| {
        s.set_present_position(waist.calibration.radians_to_ticks(0.5))
    });
    emu.with_servo(9, |s| {
        s.set_present_position(grip.calibration.radians_to_ticks(0.8298))
    });
    let state = leader.read_state().unwrap();
    assert!((state.position[0] - 0.5).abs() <= RAD_PER_TICK / 2.0);
    let follower_grip = rig.gripper.leader_to_follower(state.position[6]);
    // Within the tick quantisation scaled by the mapping's gain.
    let gain = (1.6214 - 0.6197) / (0.8298 + 0.0552);
    assert!(
        (follower_grip - 1.6214).abs() <= gain * RAD_PER_TICK / 2.0,
        "{follower_grip}"
    );
}
