//! The posed follower of a debug frame: forward kinematics of recorded or live joint states.

use std::sync::Arc;

use geomvla_recorder::station::ArmConfig;
use geomvla_recorder::station::kinematics::ArmModel;
use nalgebra::Isometry3;

use crate::debug_frame::ArmPose;

/// Poses `arm`'s follower at `joints` (waist … wrist_rotate, gripper joint), in the world
/// frame. `model` is the arm's follower model, shared between frames.
pub fn pose_arm(arm: &ArmConfig, model: &Arc<ArmModel>, joints: &[f64; 7]) -> ArmPose {
    let q: [f64; 6] = std::array::from_fn(|i| joints[i]);
    let finger = arm.gripper.follower_to_finger(joints[6]);
    let t_world_base: Isometry3<f64> = arm.t_base_arm;
    let link_poses = model
        .link_poses(&q, finger)
        .into_iter()
        .map(|p| t_world_base * p)
        .collect();
    ArmPose {
        name: arm.name.clone(),
        model: model.clone(),
        t_world_base,
        joints: *joints,
        finger,
        link_poses,
        ee_pose: t_world_base * model.ee_pose(&q),
    }
}

/// Gripper openness in [0, 1] of a follower gripper joint value (the model's convention).
pub fn gripper_open(arm: &ArmConfig, gripper_joint: f64) -> f64 {
    arm.gripper
        .follower_normalize(gripper_joint)
        .clamp(0.0, 1.0)
}
