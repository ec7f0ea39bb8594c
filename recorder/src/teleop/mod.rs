//! Leader → follower teleoperation (ALOHA): the six arm joints copy 1:1, the gripper maps
//! through `follower_unnormalize(leader_normalize(x))`, and every target is clamped to the
//! follower's limits and per-tick step before it is sent. [`control`] runs that loop at the
//! station's control rate on its own thread, paced by [`crate::clock::Ticker`].

pub mod control;
pub mod realtime;

pub use control::{ControlLoop, ControlReport, TeleopError, TickRecord};

use crate::station::arm::{JOINTS, JointLimits, first_non_finite};
use crate::station::{GripperCalibration, leader_to_follower};

/// The whole per-tick mapping: [`leader_to_follower`] then [`JointLimits::clamp_step`]
/// against the previous command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TeleopMapping {
    pub gripper: GripperCalibration,
    pub limits: JointLimits,
}

impl TeleopMapping {
    /// The follower command for leader positions `leader`, given the last command sent.
    pub fn follower_command(
        &self,
        previous: &[f64; JOINTS],
        leader: &[f64; JOINTS],
    ) -> [f64; JOINTS] {
        self.limits
            .clamp_step(previous, &leader_to_follower(leader, &self.gripper))
    }

    /// [`Self::follower_command`], or `Err` naming the joint when a leader position (or its
    /// mapped follower target) is NaN or infinite: such a reading is rejected as a whole,
    /// nothing of it may reach a servo.
    pub fn checked_command(
        &self,
        previous: &[f64; JOINTS],
        leader: &[f64; JOINTS],
    ) -> Result<[f64; JOINTS], String> {
        if let Some(bad) = first_non_finite(leader) {
            return Err(format!("non-finite leader position {bad}"));
        }
        let mapped = leader_to_follower(leader, &self.gripper);
        if let Some(bad) = first_non_finite(&mapped) {
            return Err(format!("non-finite follower target {bad}"));
        }
        Ok(self.limits.clamp_step(previous, &mapped))
    }
}
