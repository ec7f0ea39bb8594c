//! Rig configuration (TOML): the serial port, servo IDs, calibration, limits, modes and
//! failure policy of the leader and follower arm of one ALOHA side.

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use serde::Deserialize;
use thiserror::Error;

use super::bus::BusConfig;
use super::control_table::OperatingMode;
use super::packet::MAX_ID;
use super::units::{JointCalibration, TICKS_PER_TURN};
use crate::station::arm::{JOINT_NAMES, JOINTS, JointLimits};
use crate::station::gripper::{GripperMapping, GripperRange};

/// A rig file that cannot be used.
#[derive(Debug, Error)]
pub enum RigError {
    /// The file could not be read.
    #[error("{origin}: cannot read rig config: {source}")]
    Io {
        origin: String,
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML, or a field is missing, unknown or of the wrong type.
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    /// A field has an unusable value.
    #[error("{origin}: {field}: {message}")]
    Invalid {
        origin: String,
        /// Dotted path of the field, e.g. `follower.joints[2].id`.
        field: String,
        message: String,
    },
}

/// What the arm does when the bus fails beyond its retries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailurePolicy {
    /// Command every reachable servo to its last read position (torque stays on).
    Hold,
    /// Switch torque off on every reachable servo (broadcast).
    TorqueOff,
}

/// Leader (moved by hand, torque off) or follower (driven).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Leader,
    Follower,
}

/// Servo control mode of a joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointMode {
    /// Position control (Operating Mode 3).
    Position,
    /// Current-based position control (Operating Mode 5), with the joint's current limit.
    CurrentBasedPosition,
}

impl JointMode {
    /// The Operating Mode register value.
    pub fn operating_mode(self) -> OperatingMode {
        match self {
            JointMode::Position => OperatingMode::Position,
            JointMode::CurrentBasedPosition => OperatingMode::CurrentBasedPosition,
        }
    }
}

/// One joint of an arm.
#[derive(Clone, Debug, PartialEq)]
pub struct JointConfig {
    /// One of [`JOINT_NAMES`], in that order.
    pub name: String,
    /// Servo ID.
    pub id: u8,
    /// Shadow servo driven through its Secondary ID (= `id`), if the joint has two motors.
    pub shadow_id: Option<u8>,
    /// Whether the shadow servo runs reversed (Drive Mode bit 0), as mounted on ALOHA2.
    pub shadow_reverse: bool,
    /// Ticks ↔ radians.
    pub calibration: JointCalibration,
    /// Position limits (radians).
    pub lower: f64,
    pub upper: f64,
    /// Largest target change per control tick (radians).
    pub max_step: f64,
    pub mode: JointMode,
    /// Current Limit register value (unit 2.69 mA), written at setup if given.
    pub current_limit: Option<u16>,
    /// Profile Velocity register value (unit 0.229 rev/min, 0 = unlimited), if given.
    pub profile_velocity: Option<u32>,
}

/// One arm on one serial port.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmConfig {
    /// Arm name used in errors and recordings, e.g. `follower_right`.
    pub name: String,
    pub role: Role,
    /// Serial device, e.g. `/dev/ttyDXL_follower_right`.
    pub port: String,
    /// Baud rate (ALOHA2: 1 000 000).
    pub baud: u32,
    pub failure_policy: FailurePolicy,
    /// Timeout and retries of each bus transaction.
    pub bus: BusConfig,
    /// The seven joints in [`JOINT_NAMES`] order.
    pub joints: Vec<JointConfig>,
}

impl ArmConfig {
    /// Position limits and per-tick step limits for [`JointLimits::clamp_step`].
    pub fn limits(&self) -> JointLimits {
        JointLimits {
            lower: std::array::from_fn(|i| self.joints[i].lower),
            upper: std::array::from_fn(|i| self.joints[i].upper),
            max_step: std::array::from_fn(|i| self.joints[i].max_step),
        }
    }

    /// Every servo ID on the bus: joints then shadows, in joint order.
    pub fn servo_ids(&self) -> Vec<u8> {
        let mut ids = Vec::with_capacity(9);
        for j in &self.joints {
            ids.push(j.id);
            if let Some(s) = j.shadow_id {
                ids.push(s);
            }
        }
        ids
    }
}

/// One ALOHA side: leader arm, follower arm and the gripper mapping between them.
#[derive(Clone, Debug, PartialEq)]
pub struct RigConfig {
    pub name: String,
    pub gripper: GripperMapping,
    pub leader: ArmConfig,
    pub follower: ArmConfig,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRig {
    name: String,
    gripper: RawGripper,
    leader: RawArm,
    follower: RawArm,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGripper {
    leader: GripperRange,
    follower: GripperRange,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArm {
    name: String,
    role: Role,
    port: String,
    baud: u32,
    failure_policy: FailurePolicy,
    retries: u32,
    timeout_ms: u64,
    joints: Vec<RawJoint>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    name: String,
    id: u8,
    shadow_id: Option<u8>,
    #[serde(default)]
    shadow_reverse: bool,
    offset: f64,
    direction: i8,
    lower: f64,
    upper: f64,
    max_step: f64,
    mode: JointMode,
    current_limit: Option<u16>,
    profile_velocity: Option<u32>,
}

impl RigConfig {
    /// Reads and validates a rig file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, RigError> {
        let origin = path.as_ref().display().to_string();
        let text = std::fs::read_to_string(path.as_ref()).map_err(|source| RigError::Io {
            origin: origin.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &origin)
    }

    /// Parses and validates rig TOML; `origin` (a file name) prefixes every error.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, RigError> {
        let raw: RawRig = toml::from_str(text).map_err(|e| RigError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let invalid = |field: String, message: String| RigError::Invalid {
            origin: origin.to_string(),
            field,
            message,
        };
        for (which, cal) in [
            ("gripper.leader", raw.gripper.leader),
            ("gripper.follower", raw.gripper.follower),
        ] {
            if !cal.open.is_finite() || !cal.close.is_finite() || cal.open == cal.close {
                return Err(invalid(
                    which.into(),
                    format!(
                        "open ({}) and close ({}) must be finite and different",
                        cal.open, cal.close
                    ),
                ));
            }
        }
        let leader = validate_arm(raw.leader, "leader", Role::Leader, &invalid)?;
        let follower = validate_arm(raw.follower, "follower", Role::Follower, &invalid)?;
        Ok(RigConfig {
            name: raw.name,
            gripper: GripperMapping {
                leader: raw.gripper.leader,
                follower: raw.gripper.follower,
            },
            leader,
            follower,
        })
    }
}

fn validate_arm(
    raw: RawArm,
    key: &str,
    role: Role,
    invalid: &dyn Fn(String, String) -> RigError,
) -> Result<ArmConfig, RigError> {
    let at = |f: &str| format!("{key}.{f}");
    if raw.role != role {
        return Err(invalid(
            at("role"),
            format!("the [{key}] arm must have role \"{key}\""),
        ));
    }
    if raw.port.trim().is_empty() {
        return Err(invalid(at("port"), "empty serial port path".into()));
    }
    if raw.baud == 0 {
        return Err(invalid(at("baud"), "baud rate must be positive".into()));
    }
    if raw.retries > 100 {
        return Err(invalid(
            at("retries"),
            format!("{} retries is more than 100", raw.retries),
        ));
    }
    if !(1..=1000).contains(&raw.timeout_ms) {
        return Err(invalid(
            at("timeout_ms"),
            format!("{} ms is outside 1..=1000", raw.timeout_ms),
        ));
    }
    if raw.joints.len() != JOINTS {
        return Err(invalid(
            at("joints"),
            format!(
                "{} joints given, expected {JOINTS}: {}",
                raw.joints.len(),
                JOINT_NAMES.join(", ")
            ),
        ));
    }
    let mut used: HashMap<u8, String> = HashMap::new();
    let mut joints = Vec::with_capacity(JOINTS);
    for (i, j) in raw.joints.into_iter().enumerate() {
        let jat = |f: &str| format!("{key}.joints[{i}].{f}");
        if j.name != JOINT_NAMES[i] {
            return Err(invalid(
                jat("name"),
                format!(
                    "expected \"{}\" (joint order: {}), found \"{}\"",
                    JOINT_NAMES[i],
                    JOINT_NAMES.join(", "),
                    j.name
                ),
            ));
        }
        for (field, id) in [("id", Some(j.id)), ("shadow_id", j.shadow_id)] {
            let Some(id) = id else { continue };
            if id > MAX_ID {
                return Err(invalid(
                    jat(field),
                    format!("servo id {id} is outside 0..={MAX_ID}"),
                ));
            }
            if let Some(other) = used.insert(id, format!("{}.{field}", j.name)) {
                return Err(invalid(
                    jat(field),
                    format!("servo id {id} is already used by {other}"),
                ));
            }
        }
        if j.direction != 1 && j.direction != -1 {
            return Err(invalid(
                jat("direction"),
                format!("must be 1 or -1, found {}", j.direction),
            ));
        }
        if !j.offset.is_finite() {
            return Err(invalid(jat("offset"), "must be finite".into()));
        }
        if !(j.lower.is_finite() && j.upper.is_finite() && j.lower < j.upper) {
            return Err(invalid(
                jat("lower"),
                format!(
                    "limits must be finite with lower < upper, found {} .. {}",
                    j.lower, j.upper
                ),
            ));
        }
        if !(j.max_step.is_finite() && j.max_step > 0.0) {
            return Err(invalid(
                jat("max_step"),
                format!("must be positive, found {}", j.max_step),
            ));
        }
        let calibration = JointCalibration {
            offset: j.offset,
            direction: f64::from(j.direction),
        };
        for (field, angle) in [("lower", j.lower), ("upper", j.upper)] {
            let t = calibration.radians_to_ticks(angle);
            if !(0..TICKS_PER_TURN).contains(&t) {
                return Err(invalid(
                    jat(field),
                    format!(
                        "{angle} rad is servo position {t}, outside the single-turn range 0..={} \
                         (check offset and direction)",
                        TICKS_PER_TURN - 1
                    ),
                ));
            }
        }
        if let Some(c) = j.current_limit
            && c > 2047
        {
            return Err(invalid(
                jat("current_limit"),
                format!("{c} is above the X-series maximum 2047"),
            ));
        }
        if j.mode == JointMode::CurrentBasedPosition && j.current_limit.is_none() {
            return Err(invalid(
                jat("current_limit"),
                "required in current_based_position mode".into(),
            ));
        }
        if j.shadow_reverse && j.shadow_id.is_none() {
            return Err(invalid(
                jat("shadow_reverse"),
                "set without a shadow_id".into(),
            ));
        }
        joints.push(JointConfig {
            name: j.name,
            id: j.id,
            shadow_id: j.shadow_id,
            shadow_reverse: j.shadow_reverse,
            calibration,
            lower: j.lower,
            upper: j.upper,
            max_step: j.max_step,
            mode: j.mode,
            current_limit: j.current_limit,
            profile_velocity: j.profile_velocity,
        });
    }
    Ok(ArmConfig {
        name: raw.name,
        role,
        port: raw.port,
        baud: raw.baud,
        failure_policy: raw.failure_policy,
        bus: BusConfig {
            timeout: Duration::from_millis(raw.timeout_ms),
            retries: raw.retries,
        },
        joints,
    })
}
