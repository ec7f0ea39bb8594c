//! ALOHA's gripper mapping: the leader's gripper handle angle is normalised to [0, 1]
//! (0 closed, 1 open) with the leader's calibration and un-normalised with the follower's.

use serde::Deserialize;

/// Open and closed gripper joint angles (radians) of one arm.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperCalibration {
    pub open: f64,
    pub close: f64,
}

impl GripperCalibration {
    /// ALOHA2 leader (WidowX 250 S handle): open 0.8298, close −0.0552.
    pub const ALOHA2_LEADER: Self = Self {
        open: 0.8298,
        close: -0.0552,
    };
    /// ALOHA2 follower (ViperX 300 S gripper): open 1.6214, close 0.6197.
    pub const ALOHA2_FOLLOWER: Self = Self {
        open: 1.6214,
        close: 0.6197,
    };

    /// `(x − close) / (open − close)`: 0 closed, 1 open (not clamped, as in ALOHA).
    pub fn normalize(&self, x: f64) -> f64 {
        (x - self.close) / (self.open - self.close)
    }

    /// Inverse of [`normalize`](Self::normalize): `x · (open − close) + close`.
    pub fn unnormalize(&self, x: f64) -> f64 {
        x * (self.open - self.close) + self.close
    }
}

/// Leader → follower gripper mapping of one ALOHA side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperMapping {
    pub leader: GripperCalibration,
    pub follower: GripperCalibration,
}

impl GripperMapping {
    /// The ALOHA2 constants.
    pub const ALOHA2: Self = Self {
        leader: GripperCalibration::ALOHA2_LEADER,
        follower: GripperCalibration::ALOHA2_FOLLOWER,
    };

    /// Follower gripper joint target for a leader gripper joint angle:
    /// `follower.unnormalize(leader.normalize(x))`.
    pub fn leader_to_follower(&self, leader_angle: f64) -> f64 {
        self.follower
            .unnormalize(self.leader.normalize(leader_angle))
    }

    /// The follower's gripper angle as the normalised opening (0 closed, 1 open), the form
    /// ALOHA records as the gripper action.
    pub fn follower_normalized(&self, follower_angle: f64) -> f64 {
        self.follower.normalize(follower_angle)
    }
}
