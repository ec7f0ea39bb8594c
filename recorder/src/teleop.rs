//! Leader → follower teleoperation mapping (ALOHA): the six arm joints copy 1:1, the gripper
//! maps through `follower_unnormalize(leader_normalize(x))`.

use crate::arm::{ARM_JOINTS, JOINTS};
use crate::station::GripperCalibration;

/// Follower joint targets for leader joint positions.
pub fn leader_to_follower(leader: &[f64; JOINTS], gripper: &GripperCalibration) -> [f64; JOINTS] {
    let mut out = *leader;
    out[ARM_JOINTS] = gripper.leader_to_follower(leader[ARM_JOINTS]);
    out
}
