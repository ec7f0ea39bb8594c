//! The arm interface shared by the simulated station and the Dynamixel backend.

use thiserror::Error;

/// Number of arm joints, without the gripper.
pub const ARM_JOINTS: usize = 6;
/// Arm joints plus the gripper.
pub const JOINTS: usize = 7;
/// Joint order used everywhere (README, Conventions): six arm joints, then the gripper.
pub const JOINT_NAMES: [&str; JOINTS] = [
    "waist",
    "shoulder",
    "elbow",
    "forearm_roll",
    "wrist_angle",
    "wrist_rotate",
    "gripper",
];
/// ALOHA's start pose of the six arm joints (radians).
pub const START_POSE: [f64; ARM_JOINTS] = [0.0, -0.96, 1.16, 0.0, -0.3, 0.0];

/// Measured state of one arm in radians (gripper: gripper motor angle in radians, as ALOHA).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointState {
    pub position: [f64; JOINTS],
    pub velocity: [f64; JOINTS],
    /// Motor current in amperes where measured, 0 otherwise.
    pub effort: [f64; JOINTS],
}

/// Errors of an arm backend.
#[derive(Debug, Error)]
pub enum ArmError {
    /// The bus or link to the arm failed (after retries).
    #[error("arm {arm}: communication failed: {message}")]
    Communication { arm: String, message: String },
    /// The arm reported a hardware fault or refused a command.
    #[error("arm {arm}: fault: {message}")]
    Fault { arm: String, message: String },
    /// The arm's configuration is unusable.
    #[error("arm {arm}: configuration: {message}")]
    Config { arm: String, message: String },
}

/// An arm that can be read and commanded in joint space.
pub trait Arm: Send {
    /// Name from the station or rig config.
    fn name(&self) -> &str;
    /// Reads position, velocity and current of all joints.
    fn read_state(&mut self) -> Result<JointState, ArmError>;
    /// Sends joint targets. Callers clamp with [`JointLimits::clamp_step`] first.
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError>;
    /// Enables or disables torque on all servos.
    fn set_torque(&mut self, on: bool) -> Result<(), ArmError>;
}

/// Position limits and the largest change allowed per control tick, per joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    pub lower: [f64; JOINTS],
    pub upper: [f64; JOINTS],
    /// Maximum |target - previous target| per tick.
    pub max_step: [f64; JOINTS],
}

impl JointLimits {
    /// Clamps `target` into the position limits and to at most `max_step` away from
    /// `previous`, the last command sent (non-finite targets keep the previous value).
    pub fn clamp_step(&self, previous: &[f64; JOINTS], target: &[f64; JOINTS]) -> [f64; JOINTS] {
        std::array::from_fn(|i| {
            let t = if target[i].is_finite() {
                target[i]
            } else {
                previous[i]
            };
            let stepped = t.clamp(
                previous[i] - self.max_step[i],
                previous[i] + self.max_step[i],
            );
            stepped.clamp(self.lower[i], self.upper[i])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_step_respects_limits_and_rate() {
        let lim = JointLimits {
            lower: [-1.0; JOINTS],
            upper: [1.0; JOINTS],
            max_step: [0.1; JOINTS],
        };
        let prev = [0.0; JOINTS];
        let mut target = [5.0; JOINTS];
        target[1] = -0.05;
        target[2] = f64::NAN;
        let out = lim.clamp_step(&prev, &target);
        assert_eq!(out[0], 0.1);
        assert_eq!(out[1], -0.05);
        assert_eq!(out[2], 0.0);
        let far = [2.0; JOINTS];
        assert_eq!(lim.clamp_step(&far, &far)[0], 1.0);
    }
}
