//! End-effector teleoperation: key presses integrate the tool pose, IK follows it, and the
//! gripper closes at its rate — checked through forward kinematics.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use crossbeam_channel::unbounded;
use geomvla_recorder::devices::leader::cartesian::GRIPPER_RATE;
use geomvla_recorder::devices::leader::keyboard::{HOLD_TICKS, KeyboardSource, LINEAR_SPEED};
use geomvla_recorder::devices::leader::{CartesianLeader, Leader, LeaderInput};
use geomvla_recorder::lifecycle::LifecycleEvent;
use geomvla_recorder::sim::{SimWorld, Task};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::arm::{ARM_JOINTS, JOINTS};

#[test]
fn keys_move_the_tool_in_a_straight_line_and_close_the_gripper() {
    let station = StationConfig::builtin_sim().unwrap();
    let world = SimWorld::new(station.clone(), Task::StackBlocks.layout(0));
    let arm = &station.arms[0];
    let (tx, rx) = unbounded();
    let mut leader = CartesianLeader::new(
        arm.follower.clone(),
        arm.gripper,
        Box::new(KeyboardSource::from_keys(rx)),
    );
    let follower = world.joint_state(0);
    let command: [f64; JOINTS] = follower.position;
    let q0: [f64; ARM_JOINTS] = std::array::from_fn(|i| command[i]);
    let start = arm.follower.ee_pose(&q0);
    // `r` = +z for HOLD_TICKS ticks, `c` = close, `N` passes through as a lifecycle event.
    for k in [b'r', b'c', b'N'] {
        tx.send(k).unwrap();
    }
    let mut target = command;
    for _ in 0..HOLD_TICKS + 5 {
        let input = LeaderInput {
            follower: &follower,
            command: &command,
            world: Some(&world),
            recording: true,
            dt: 0.02,
        };
        target = leader.read(&input).unwrap().target;
    }
    let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| target[i]);
    let end = arm.follower.ee_pose(&q);
    let moved = end.translation.vector - start.translation.vector;
    let want = LINEAR_SPEED * 0.02 * HOLD_TICKS as f64;
    assert!(
        (moved.z - want).abs() < 2e-4,
        "moved {moved:?}, want z {want}"
    );
    assert!(moved.x.abs() < 2e-4 && moved.y.abs() < 2e-4, "{moved:?}");
    assert!(end.rotation.angle_to(&start.rotation) < 2e-3);
    assert_eq!(leader.ik_failures, 0);
    // The gripper closed for 15 ticks at GRIPPER_RATE from fully open.
    let opening = arm.gripper.leader_normalize(target[ARM_JOINTS]);
    let expect = 1.0 - GRIPPER_RATE * 0.02 * (HOLD_TICKS + 5) as f64;
    assert!((opening - expect).abs() < 1e-9, "{opening} vs {expect}");
    assert_eq!(leader.poll_events(), vec![LifecycleEvent::Next]);
}
