//! ALOHA's gripper mapping: the leader's gripper handle angle is normalised to [0, 1]
//! (0 closed, 1 open) with the leader's calibration and un-normalised with the follower's.

use serde::Deserialize;

use super::arm::{ARM_JOINTS, JOINTS};

/// Open and closed gripper joint angles (radians) of one arm.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperRange {
    pub open: f64,
    pub close: f64,
}

impl GripperRange {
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
    pub leader: GripperRange,
    pub follower: GripperRange,
}

impl GripperMapping {
    /// The ALOHA2 constants.
    pub const ALOHA2: Self = Self {
        leader: GripperRange::ALOHA2_LEADER,
        follower: GripperRange::ALOHA2_FOLLOWER,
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

/// ALOHA gripper calibration: motor angles (rad) of leader and follower at open/close and the
/// follower's finger joint (m) at open/close.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperCalibration {
    pub leader_open: f64,
    pub leader_close: f64,
    pub follower_open: f64,
    pub follower_close: f64,
    pub finger_open: f64,
    pub finger_close: f64,
}

impl GripperCalibration {
    /// The same calibration as the Dynamixel rig's [`GripperMapping`] (leader and follower
    /// motor angles at open/close): the one implementation of ALOHA's mapping.
    pub fn mapping(&self) -> GripperMapping {
        GripperMapping {
            leader: GripperRange {
                open: self.leader_open,
                close: self.leader_close,
            },
            follower: GripperRange {
                open: self.follower_open,
                close: self.follower_close,
            },
        }
    }
    /// Leader gripper angle → 0 (closed) … 1 (open).
    pub fn leader_normalize(&self, x: f64) -> f64 {
        self.mapping().leader.normalize(x)
    }
    /// Follower gripper angle → 0 (closed) … 1 (open).
    pub fn follower_normalize(&self, x: f64) -> f64 {
        self.mapping().follower.normalize(x)
    }
    /// 0 … 1 → follower gripper angle.
    pub fn follower_unnormalize(&self, n: f64) -> f64 {
        self.mapping().follower.unnormalize(n)
    }
    /// ALOHA's teleop mapping `follower_unnormalize(leader_normalize(x))`.
    pub fn leader_to_follower(&self, leader: f64) -> f64 {
        self.mapping().leader_to_follower(leader)
    }
    /// 0 … 1 → leader gripper angle (the scripted experts' virtual leader).
    pub fn leader_unnormalize(&self, n: f64) -> f64 {
        self.mapping().leader.unnormalize(n)
    }
    /// The inverse of [`Self::leader_to_follower`]: the leader angle a virtual leader holds to
    /// keep the follower's gripper at `follower`.
    pub fn follower_to_leader(&self, follower: f64) -> f64 {
        self.leader_unnormalize(self.follower_normalize(follower))
    }
    /// Follower gripper angle → finger joint opening (m), linear between the calibration ends.
    pub fn follower_to_finger(&self, follower: f64) -> f64 {
        let n = self.follower_normalize(follower);
        self.finger_close + n * (self.finger_open - self.finger_close)
    }
}

/// Follower joint targets for leader joint positions: the six arm joints copy 1:1, the
/// gripper maps through [`GripperCalibration::leader_to_follower`].
pub fn leader_to_follower(leader: &[f64; JOINTS], gripper: &GripperCalibration) -> [f64; JOINTS] {
    let mut out = *leader;
    out[ARM_JOINTS] = gripper.leader_to_follower(leader[ARM_JOINTS]);
    out
}
