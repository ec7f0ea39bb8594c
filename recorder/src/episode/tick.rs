//! What the control loop records at one tick: each arm's follower and leader state, the
//! command sent and the end-effector pose.

use nalgebra::Isometry3;

use crate::station::arm::{JOINTS, JointState};

/// One arm at one control tick.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmSample {
    /// Measured follower state.
    pub follower: JointState,
    /// Measured leader state (teleoperation only).
    pub leader: Option<JointState>,
    /// Joint targets sent to the follower at this tick.
    pub action: Option<[f64; JOINTS]>,
    /// End-effector pose `T_base_ee` in the arm's base frame.
    pub ee_pose: Option<Isometry3<f64>>,
}

/// Everything the control loop records at one tick, all stamped `stamp_ns`.
#[derive(Clone, Debug, PartialEq)]
pub struct Tick {
    /// Tick time in nanoseconds.
    pub stamp_ns: u64,
    /// One sample per arm, in the order of [`EpisodeMeta::arms`](super::EpisodeMeta::arms).
    pub arms: Vec<ArmSample>,
}
