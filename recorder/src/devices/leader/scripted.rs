//! The scripted expert of a simulated task as a leader (a virtual leader arm), optionally
//! with a [`Disturbance`] pushing the follower off the expert's path.

use super::disturbance::Disturbance;
use super::{Leader, LeaderError, LeaderInput, LeaderOutput};
use crate::sim::{ScriptedExpert, Task};
use crate::station::GripperCalibration;
use crate::station::arm::{ARM_JOINTS, JOINTS, JointState};

/// Drives the simulated follower with [`ScriptedExpert`] while recording; holds the last
/// command otherwise (countdown and reset periods). With a disturbance, the follower's target
/// is the expert's plus the disturbance's offset while the expert acts, and the leader state
/// (what the episode records as the leader) stays the expert's own target.
pub struct ScriptedLeader {
    task: Task,
    gripper: GripperCalibration,
    expert: Option<ScriptedExpert>,
    disturbance: Option<Disturbance>,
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
            disturbance: None,
            last: None,
            done: false,
        }
    }

    /// The same leader, disturbing the follower with `disturbance` (see [`Disturbance`]).
    pub fn with_disturbance(mut self, disturbance: Disturbance) -> Self {
        self.disturbance = Some(disturbance);
        self
    }

    /// Why the expert gave up, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.expert.as_ref().and_then(|e| e.failure())
    }

    /// The follower command expressed in leader space (gripper mapped back).
    fn hold(&self, command: &[f64; JOINTS]) -> [f64; JOINTS] {
        let mut q = *command;
        q[ARM_JOINTS] = self.gripper.follower_to_leader(command[ARM_JOINTS]);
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
        if let Some(d) = &mut self.disturbance {
            d.start_episode();
        }
        self.last = None;
        self.done = false;
        Ok(())
    }
    fn read(&mut self, input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        let hold = self.last.unwrap_or_else(|| self.hold(input.command));
        let mut expert_target = hold;
        let mut target = hold;
        if input.recording
            && !self.done
            && let (Some(expert), Some(world)) = (self.expert.as_mut(), input.world)
        {
            match expert.next_action(world) {
                Some(a) => {
                    expert_target = a;
                    target = a;
                    if let Some(d) = &mut self.disturbance {
                        let offset = d.step(input.dt, expert.in_transit());
                        for (t, o) in target[..ARM_JOINTS].iter_mut().zip(offset) {
                            *t += o;
                        }
                    }
                }
                None => self.done = true,
            }
        }
        self.last = Some(expert_target);
        Ok(LeaderOutput {
            target,
            state: Some(JointState {
                position: expert_target,
                ..Default::default()
            }),
            done: self.done,
        })
    }
}
