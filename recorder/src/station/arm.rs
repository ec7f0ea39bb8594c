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
    /// The arm's failure action, for when a read or a command failed and the arm must be
    /// made safe without either: hold or torque off, as the backend's configuration says.
    /// Default: torque off.
    fn fail_safe(&mut self) -> Result<FailSafeAction, ArmError> {
        self.set_torque(false)?;
        Ok(FailSafeAction::TorqueOff)
    }
}

/// What an arm's failure action ([`Arm::fail_safe`]) did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailSafeAction {
    /// Every joint was commanded to its present position (torque stays on).
    Held,
    /// Torque was switched off.
    TorqueOff,
}

impl std::fmt::Display for FailSafeAction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FailSafeAction::Held => "held at its present position",
            FailSafeAction::TorqueOff => "torque switched off",
        })
    }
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
    /// Clamps `target` into the position limits and then to at most `max_step` away from
    /// `previous`, the last command sent, so both bounds hold whenever `previous` is within
    /// the limits; from outside them the command moves toward the limits by at most
    /// `max_step`. A non-finite target keeps the previous value (callers that must say why
    /// reject such a target before, see [`first_non_finite`]). `previous` must be finite.
    pub fn clamp_step(&self, previous: &[f64; JOINTS], target: &[f64; JOINTS]) -> [f64; JOINTS] {
        std::array::from_fn(|i| {
            let p = previous[i];
            let t = if target[i].is_finite() { target[i] } else { p };
            // max/min, not clamp: they cannot panic on a non-finite previous.
            let s = self.max_step[i];
            t.max(self.lower[i])
                .min(self.upper[i])
                .max(p - s)
                .min(p + s)
        })
    }

    /// These limits with every step capped at one control period of `velocity` (rad/s,
    /// e.g. the URDF's joint velocity limits): `max_step = min(max_step, velocity / hz)`.
    /// Non-finite or non-positive velocities leave their joint's step as it is.
    pub fn with_velocity_limits(mut self, velocity: &[f64; JOINTS], control_hz: f64) -> Self {
        for (step, &v) in self.max_step.iter_mut().zip(velocity) {
            let cap = v / control_hz;
            if cap.is_finite() && cap > 0.0 {
                *step = step.min(cap);
            }
        }
        self
    }
}

/// The first joint whose value is NaN or infinite, with its value: `"elbow = NaN"`.
pub fn first_non_finite(q: &[f64; JOINTS]) -> Option<String> {
    q.iter()
        .position(|v| !v.is_finite())
        .map(|i| format!("{} = {}", JOINT_NAMES[i], q[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> JointLimits {
        JointLimits {
            lower: [-1.0; JOINTS],
            upper: [1.0; JOINTS],
            max_step: [0.1; JOINTS],
        }
    }

    #[test]
    fn clamp_step_respects_limits_and_rate() {
        let lim = limits();
        let prev = [0.0; JOINTS];
        let mut target = [5.0; JOINTS];
        target[1] = -0.05;
        target[2] = f64::NAN;
        target[3] = f64::NEG_INFINITY;
        let out = lim.clamp_step(&prev, &target);
        assert_eq!(out[0], 0.1);
        assert_eq!(out[1], -0.05);
        assert_eq!(out[2], 0.0);
        assert_eq!(out[3], 0.0);
        // Near a limit the position bound wins over the step.
        let near = [0.95; JOINTS];
        assert_eq!(lim.clamp_step(&near, &[5.0; JOINTS])[0], 1.0);
    }

    /// From outside the limits (a follower that starts outside them, a limit tightened
    /// between runs) every command moves toward the limits by at most `max_step` per tick
    /// instead of jumping onto them, and never away from them.
    #[test]
    fn from_outside_the_limits_commands_move_in_by_at_most_max_step() {
        let lim = limits();
        for (start, target) in [
            (2.0, 2.0),
            (2.0, 5.0),
            (2.0, -5.0),
            (-1.5, 0.0),
            (-1.5, -3.0),
        ] {
            let mut prev = [start; JOINTS];
            for tick in 0..40 {
                let out = lim.clamp_step(&prev, &[target; JOINTS]);
                let (p, c) = (prev[0], out[0]);
                assert!(
                    (c - p).abs() <= 0.1 + 1e-12,
                    "start {start} target {target} tick {tick}: {p} -> {c}"
                );
                let outside = |x: f64| (x - x.clamp(-1.0, 1.0)).abs();
                assert!(
                    outside(c) <= outside(p) && (outside(p) == 0.0 || outside(c) < outside(p)),
                    "start {start} target {target} tick {tick}: {p} -> {c} not toward the limits"
                );
                prev = out;
            }
            // It got in, and stays in.
            assert!(
                prev[0].abs() <= 1.0,
                "start {start} target {target}: {}",
                prev[0]
            );
        }
    }

    #[test]
    fn the_step_is_capped_at_one_period_of_the_velocity_limit() {
        // 3 rad/s at 50 Hz: 0.06 rad per tick, under the configured 0.1.
        let mut velocity = [3.0; JOINTS];
        velocity[6] = f64::INFINITY;
        let lim = limits().with_velocity_limits(&velocity, 50.0);
        for i in 0..6 {
            assert!(
                (lim.max_step[i] - 0.06).abs() < 1e-12,
                "{}",
                lim.max_step[i]
            );
        }
        assert_eq!(lim.max_step[6], 0.1, "no velocity limit: the step stays");
        // A faster velocity limit does not loosen the configured step.
        assert_eq!(
            limits().with_velocity_limits(&[10.0; JOINTS], 50.0),
            limits()
        );
    }
}
