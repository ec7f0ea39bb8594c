//! The real ALOHA leader arm: a [`crate::station::arm::Arm`] (a `DynamixelArm`) with torque off, read
//! every tick.

use super::{Leader, LeaderError, LeaderInput, LeaderOutput};
use crate::station::arm::Arm;

/// A hand-moved leader arm.
pub struct ArmLeader {
    arm: Box<dyn Arm>,
}

impl ArmLeader {
    /// Takes the arm and turns its torque off so the operator can move it.
    pub fn new(mut arm: Box<dyn Arm>) -> Result<Self, LeaderError> {
        arm.set_torque(false)?;
        Ok(Self { arm })
    }
}

impl Leader for ArmLeader {
    fn name(&self) -> &str {
        self.arm.name()
    }
    fn read(&mut self, _input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        let state = self.arm.read_state()?;
        Ok(LeaderOutput {
            target: state.position,
            state: Some(state),
            done: false,
        })
    }
}
