//! The simulated gripper closing on a block at the motor's speed limit: a block anywhere
//! between the open fingers is slid to the middle and grasped; one outside them is not.

// A failed unwrap is this test failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::tasks::BLOCK_HALF;
use geomvla_recorder::sim::{SimWorld, Task};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::arm::{ARM_JOINTS, START_POSE};
use geomvla_recorder::station::kinematics::IkOptions;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Stack_blocks layout 0's red block, turned to face arm 0; arm 0's open fingers straddle it
/// top-down, `offset` metres off its middle along the closing axis; then arm 0 closes its
/// gripper at the motor's limits for two seconds. Returns the world and the block's pose
/// before the close.
fn close_on_block(offset: f64) -> (SimWorld, Isometry3<f64>) {
    let station = StationConfig::builtin_sim().unwrap();
    let mut block = Task::StackBlocks.layout(0).remove(0);
    let arm = &station.arms[0];
    let c = block.pose.translation.vector;
    let base = arm.t_base_arm.translation.vector;
    let azimuth = (c.y - base.y).atan2(c.x - base.x);
    block.pose.rotation = UnitQuaternion::from_euler_angles(0.0, 0.0, azimuth);
    let mut world = SimWorld::new(station.clone(), vec![block]);
    let resting = world.objects[0].pose;
    // Top-down: the fingers point down, they close along the block's y axis.
    let x = Vector3::new(0.0, 0.0, -1.0);
    let y = Vector3::new(-azimuth.sin(), azimuth.cos(), 0.0);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, x.cross(&y)]));
    let mut tcp = resting.translation.vector + y * offset;
    tcp.z = tcp.z.max(0.026);
    let goal = Isometry3::from_parts(Translation3::from(tcp), rotation.into());
    let q = arm
        .follower
        .solve_ik(
            &(arm.t_base_arm.inverse() * goal),
            &START_POSE,
            &IkOptions::default(),
        )
        .expect("the grasp pose is reachable");
    world.arms[0].position[..ARM_JOINTS].copy_from_slice(&q);
    let mut target = world.arms[0].position;
    world.arms[0].target = target;
    assert!((world.ee_pose(0).translation.vector - tcp).norm() < 1e-3);
    target[ARM_JOINTS] = arm.gripper.follower_close;
    for _ in 0..100 {
        // Each command moves at most one control period's step of the motor.
        world.command(0, &target);
        world.step();
    }
    (world, resting)
}

#[test]
fn a_block_in_the_middle_of_the_fingers_is_grasped() {
    let (world, _) = close_on_block(0.0);
    let grasp = world.arms[0].grasp.expect("the block is held");
    assert!((grasp.half_width - BLOCK_HALF).abs() < 1e-6);
    assert!((world.arms[0].finger - BLOCK_HALF).abs() < 1e-6);
}

#[test]
fn a_block_off_the_middle_slides_between_the_closing_fingers_and_is_grasped() {
    for offset in [0.006, -0.011, 0.016] {
        let (world, resting) = close_on_block(offset);
        let grasp = world.arms[0]
            .grasp
            .unwrap_or_else(|| panic!("a block {offset} m off the middle is held"));
        // Held centred between the fingers, having slid along the table by the offset.
        assert!(grasp.t_ee_obj.translation.y.abs() < 1e-9, "{offset}");
        let now = world.objects[0].pose.translation.vector;
        assert!((now.z - resting.translation.z).abs() < 1e-3, "{offset}");
        let slid = (now - resting.translation.vector).norm();
        assert!((slid - offset.abs()).abs() < 1e-3, "{offset}: slid {slid}");
    }
}

#[test]
fn a_block_outside_the_open_fingers_is_neither_grasped_nor_moved() {
    // The open fingers stand 37 mm from the middle; this block's near face is 38 mm away.
    let (world, resting) = close_on_block(0.058);
    assert!(world.arms[0].grasp.is_none());
    assert_eq!(world.objects[0].pose, resting);
}
