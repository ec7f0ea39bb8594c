//! The scripted expert of a simulated task as a leader (a virtual leader arm).

use super::{Leader, LeaderError, LeaderInput, LeaderOutput};
use crate::arm::{ARM_JOINTS, JOINTS, JointState};
use crate::sim::{ScriptedExpert, Task};
use crate::station::GripperCalibration;

/// Drives the simulated follower with [`ScriptedExpert`] while recording; holds the last
/// command otherwise (countdown and reset periods).
pub struct ScriptedLeader {
    task: Task,
    gripper: GripperCalibration,
    expert: Option<ScriptedExpert>,
    last: Option<[f64; JOINTS]>,
    done: bool,
}

impl ScriptedLeader {
    /// The expert of `task` for arm 0, whose gripper calibration is `gripper`.
    pub fn new(task: Task, gripper: GripperCalibration) -> Self {
        Self {
            task,
            gripper,
            expert: None,
            last: None,
            done: false,
        }
    }

    /// Why the expert gave up, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.expert.as_ref().and_then(|e| e.failure())
    }

    /// The follower command expressed in leader space (gripper mapped back).
    fn hold(&self, command: &[f64; JOINTS]) -> [f64; JOINTS] {
        let mut q = *command;
        q[ARM_JOINTS] = self
            .gripper
            .leader_unnormalize(self.gripper.follower_normalize(command[ARM_JOINTS]));
        q
    }
}

impl Leader for ScriptedLeader {
    fn name(&self) -> &str {
        "scripted"
    }
    fn start_episode(&mut self, input: &LeaderInput) -> Result<(), LeaderError> {
        let world = input.world.ok_or_else(|| LeaderError::Unsupported {
            leader: "scripted".into(),
            message: "the scripted expert needs the simulated station (--robot sim)".into(),
        })?;
        self.expert = Some(ScriptedExpert::new(self.task, world, 0));
        self.last = None;
        self.done = false;
        Ok(())
    }
    fn read(&mut self, input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        let hold = self.last.unwrap_or_else(|| self.hold(input.command));
        let mut target = hold;
        if input.recording
            && !self.done
            && let (Some(expert), Some(world)) = (self.expert.as_mut(), input.world)
        {
            match expert.next_action(world) {
                Some(a) => target = a,
                None => self.done = true,
            }
        }
        self.last = Some(target);
        Ok(LeaderOutput {
            target,
            state: Some(JointState {
                position: target,
                ..Default::default()
            }),
            done: self.done,
        })
    }
}
