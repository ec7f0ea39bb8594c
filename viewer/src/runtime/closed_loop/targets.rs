//! The joint targets of an action-chunk step: IK of the end-effector pose from the present
//! joints and the gripper from its openness, refusing non-finite steps and answers.

use geomvla_recorder::station::ArmConfig;
use geomvla_recorder::station::arm::{JOINTS, first_non_finite};
use geomvla_recorder::station::kinematics::IkOptions;

use crate::debug_frame::EePathStep;

/// Joint targets that reach `step` (world frame) from the joints `now`: IK for the six arm
/// joints (its closest solution when not exact; `false` then) and the gripper from the
/// openness.
pub fn joint_targets(
    arm: &ArmConfig,
    now: &[f64; JOINTS],
    step: &EePathStep,
) -> ([f64; JOINTS], bool) {
    let seed: [f64; 6] = std::array::from_fn(|i| now[i]);
    let target = arm.t_base_arm.inverse() * step.pose;
    let opts = IkOptions {
        restarts: 0,
        ..IkOptions::default()
    };
    let (q, exact) = match arm.follower.solve_ik(&target, &seed, &opts) {
        Ok(q) => (q, true),
        Err(e) => (e.best, false),
    };
    let mut out = [0.0; JOINTS];
    out[..6].copy_from_slice(&q);
    out[6] = arm
        .gripper
        .follower_unnormalize(step.gripper_open.clamp(0.0, 1.0));
    (out, exact)
}

/// [`joint_targets`] for a chunk step whose pose and gripper are finite, or why not: `Err`
/// names the non-finite part of the step or of the IK answer.
pub(super) fn finite_targets(
    arm: &ArmConfig,
    now: &[f64; JOINTS],
    step: &EePathStep,
) -> Result<([f64; JOINTS], bool), String> {
    let t = step.pose.translation.vector;
    let q = step.pose.rotation.coords;
    if !(t.iter().all(|v| v.is_finite()) && q.iter().all(|v| v.is_finite())) {
        return Err(format!(
            "non-finite end-effector pose from the policy (translation {:?}, rotation {:?})",
            t.as_slice(),
            q.as_slice()
        ));
    }
    if !step.gripper_open.is_finite() {
        return Err(format!(
            "non-finite gripper openness {} from the policy",
            step.gripper_open
        ));
    }
    let (target, exact) = joint_targets(arm, now, step);
    match first_non_finite(&target) {
        Some(bad) => Err(format!("non-finite IK joint target {bad}")),
        None => Ok((target, exact)),
    }
}
