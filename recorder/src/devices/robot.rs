//! The follower side of the control loop: the simulated station or a real arm.

use nalgebra::Isometry3;

use crate::sim::{SimWorld, Task};
use crate::station::StationConfig;
use crate::station::arm::{
    ARM_JOINTS, Arm, ArmError, FailSafeAction, JOINTS, JointLimits, JointState,
};
use crate::station::kinematics::ArmModel;

/// What the control loop drives: one follower arm (ALOHA one side).
pub trait Robot: Send {
    /// Arm name used for topics (`/follower_<arm>/...`).
    fn arm_name(&self) -> &str;
    /// Position limits and per-tick step of the follower.
    fn limits(&self) -> JointLimits;
    /// Joint velocity limits (rad/s) where known (the URDF's), `INFINITY` for a joint
    /// without one; `None` when [`Self::limits`] already account for them.
    fn velocity_limits(&self) -> Option<[f64; JOINTS]> {
        None
    }
    /// The limits a loop at `control_hz` clamps with: [`Self::limits`] with every step
    /// capped at one control period of [`Self::velocity_limits`].
    fn control_limits(&self, control_hz: f64) -> JointLimits {
        match self.velocity_limits() {
            Some(v) => self.limits().with_velocity_limits(&v, control_hz),
            None => self.limits(),
        }
    }
    /// Reads the follower's joint state.
    fn read(&mut self) -> Result<JointState, ArmError>;
    /// Sends clamped joint targets.
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError>;
    /// Advances simulated time by one control period (hardware: nothing).
    fn step(&mut self) {}
    /// The simulated world, if this is the simulator.
    fn world(&self) -> Option<&SimWorld> {
        None
    }
    /// Prepares the scene of a new episode (simulator: the task layout for `seed`;
    /// hardware: nothing, the operator resets the scene).
    fn prepare_episode(&mut self, _seed: u64) {}
    /// T_base_ee for a follower state, where the kinematics are known.
    fn ee_pose(&self, state: &JointState) -> Option<Isometry3<f64>>;
    /// The follower's failure action (hold or torque off, see [`Arm::fail_safe`]) for when
    /// reading or commanding it failed. Default: there is none (an error says so).
    fn fail_safe(&mut self) -> Result<FailSafeAction, ArmError> {
        Err(ArmError::Config {
            arm: self.arm_name().to_string(),
            message: "no failure action".into(),
        })
    }
}

/// The simulated station driven as a robot: arm 0 is the follower.
pub struct SimRobot {
    world: SimWorld,
    task: Task,
}

impl SimRobot {
    /// The station with `task`'s layout for `seed`.
    pub fn new(station: StationConfig, task: Task, seed: u64) -> Self {
        Self {
            world: SimWorld::new(station, task.layout(seed)),
            task,
        }
    }

    /// The task whose layouts are used.
    pub fn task(&self) -> Task {
        self.task
    }
}

impl Robot for SimRobot {
    fn arm_name(&self) -> &str {
        &self.world.station.arms[0].name
    }
    fn limits(&self) -> JointLimits {
        *self.world.limits(0)
    }
    fn read(&mut self) -> Result<JointState, ArmError> {
        Ok(self.world.joint_state(0))
    }
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError> {
        self.world.command(0, target);
        Ok(())
    }
    fn step(&mut self) {
        self.world.step();
    }
    fn world(&self) -> Option<&SimWorld> {
        Some(&self.world)
    }
    fn prepare_episode(&mut self, seed: u64) {
        let time = self.world.time_ns;
        self.world = SimWorld::new(self.world.station.clone(), self.task.layout(seed));
        self.world.time_ns = time;
    }
    /// Holds: the simulated arm's targets become its present position.
    fn fail_safe(&mut self) -> Result<FailSafeAction, ArmError> {
        let q = self.world.joint_state(0).position;
        self.world.command(0, &q);
        Ok(FailSafeAction::Held)
    }
    fn ee_pose(&self, state: &JointState) -> Option<Isometry3<f64>> {
        let cfg = &self.world.station.arms[0];
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| state.position[i]);
        Some(cfg.follower.ee_pose(&q))
    }
}

/// A real follower arm (for example a [`crate::devices::dynamixel::DynamixelArm`]).
pub struct ArmRobot {
    arm: Box<dyn Arm>,
    limits: JointLimits,
    model: Option<ArmModel>,
}

impl ArmRobot {
    /// Wraps `arm` with its limits and, if known, its kinematic model; enables torque.
    pub fn new(
        mut arm: Box<dyn Arm>,
        limits: JointLimits,
        model: Option<ArmModel>,
    ) -> Result<Self, ArmError> {
        arm.set_torque(true)?;
        Ok(Self { arm, limits, model })
    }
}

impl Robot for ArmRobot {
    fn arm_name(&self) -> &str {
        self.arm.name()
    }
    fn limits(&self) -> JointLimits {
        self.limits
    }
    fn read(&mut self) -> Result<JointState, ArmError> {
        self.arm.read_state()
    }
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError> {
        self.arm.command(target)
    }
    /// The arm joints' URDF velocity limits, where the kinematic model is known (the
    /// gripper's motor angle has none there).
    fn velocity_limits(&self) -> Option<[f64; JOINTS]> {
        let v = self.model.as_ref()?.arm_velocity_limits();
        Some(std::array::from_fn(|i| {
            if i < ARM_JOINTS { v[i] } else { f64::INFINITY }
        }))
    }
    fn ee_pose(&self, state: &JointState) -> Option<Isometry3<f64>> {
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| state.position[i]);
        self.model.as_ref().map(|m| m.ee_pose(&q))
    }
    fn fail_safe(&mut self) -> Result<FailSafeAction, ArmError> {
        self.arm.fail_safe()
    }
}
