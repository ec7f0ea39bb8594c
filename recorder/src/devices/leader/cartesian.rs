//! End-effector teleoperation: Cartesian velocity commands (from a gamepad or keys) integrate
//! the tool pose, [`ArmModel::solve_ik`] turns it into joint targets, and gripper open/close
//! commands move the gripper at a fixed rate.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::{Leader, LeaderError, LeaderInput, LeaderOutput};
use crate::lifecycle::LifecycleEvent;
use crate::station::GripperCalibration;
use crate::station::arm::{ARM_JOINTS, JOINTS, JointState};
use crate::station::kinematics::{ArmModel, IkOptions};

/// Gripper opening rate (normalised opening per second).
pub const GRIPPER_RATE: f64 = 1.5;

/// One tick of input: velocities in the arm's base frame and a gripper request.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CartesianCommand {
    /// Tool linear velocity (m/s).
    pub linear: Vector3<f64>,
    /// Tool angular velocity (rad/s), about the tool centre point.
    pub angular: Vector3<f64>,
    /// `Some(true)` open, `Some(false)` close, `None` keep moving towards the last request.
    pub gripper: Option<bool>,
}

/// An input device read once per tick.
pub trait CartesianSource: Send {
    /// Device name.
    fn name(&self) -> &str;
    /// The command for this tick and the lifecycle events since the last poll.
    fn poll(&mut self) -> Result<(CartesianCommand, Vec<LifecycleEvent>), LeaderError>;
}

/// A virtual leader whose joint positions follow the commanded tool pose through IK.
pub struct CartesianLeader {
    model: ArmModel,
    gripper: GripperCalibration,
    source: Box<dyn CartesianSource>,
    q: Option<[f64; ARM_JOINTS]>,
    pose: Isometry3<f64>,
    opening: f64,
    open_target: f64,
    events: Vec<LifecycleEvent>,
    /// Ticks where IK found no solution and the arm held.
    pub ik_failures: u64,
}

impl CartesianLeader {
    /// A leader for the follower `model` (kinematics in the arm's own base frame).
    pub fn new(
        model: ArmModel,
        gripper: GripperCalibration,
        source: Box<dyn CartesianSource>,
    ) -> Self {
        Self {
            model,
            gripper,
            source,
            q: None,
            pose: Isometry3::identity(),
            opening: 1.0,
            open_target: 1.0,
            events: Vec::new(),
            ik_failures: 0,
        }
    }

    /// The tool pose being commanded (T_armbase_ee).
    pub fn commanded_pose(&self) -> Isometry3<f64> {
        self.pose
    }

    fn sync(&mut self, command: &[f64; JOINTS]) {
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| command[i]);
        self.pose = self.model.ee_pose(&q);
        self.q = Some(q);
        self.opening = self
            .gripper
            .follower_normalize(command[ARM_JOINTS])
            .clamp(0.0, 1.0);
        self.open_target = self.opening.round();
    }
}

impl Leader for CartesianLeader {
    fn name(&self) -> &str {
        self.source.name()
    }

    fn read(&mut self, input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        if self.q.is_none() {
            self.sync(input.command);
        }
        let (cmd, events) = self.source.poll()?;
        self.events.extend(events);
        let q = self.q.expect("synced above");
        let dt = input.dt;
        let rot = UnitQuaternion::from_scaled_axis(cmd.angular * dt);
        let target = Isometry3::from_parts(
            Translation3::from(self.pose.translation.vector + cmd.linear * dt),
            rot * self.pose.rotation,
        );
        if cmd.linear.norm() + cmd.angular.norm() > 0.0 {
            let opts = IkOptions {
                max_iterations: 30,
                restarts: 0,
                damping_floor: 1.0,
                position_tolerance: 1e-4,
                rotation_tolerance: 1e-3,
                ..IkOptions::default()
            };
            match self.model.solve_ik(&target, &q, &opts) {
                Ok(next) => {
                    self.q = Some(next);
                    self.pose = target;
                }
                Err(_) => self.ik_failures += 1,
            }
        }
        if let Some(open) = cmd.gripper {
            self.open_target = if open { 1.0 } else { 0.0 };
        }
        let step = GRIPPER_RATE * dt;
        self.opening += (self.open_target - self.opening).clamp(-step, step);
        let q = self.q.expect("synced above");
        let mut out = [0.0; JOINTS];
        out[..ARM_JOINTS].copy_from_slice(&q);
        out[ARM_JOINTS] = self.gripper.leader_unnormalize(self.opening);
        Ok(LeaderOutput {
            target: out,
            state: Some(JointState {
                position: out,
                ..Default::default()
            }),
            done: false,
        })
    }

    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        std::mem::take(&mut self.events)
    }
}
