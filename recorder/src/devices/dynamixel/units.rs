//! Conversions between servo units and SI: ticks ↔ radians with a per-joint offset and
//! direction, velocity and current units of the X-series.

use std::f64::consts::TAU;

/// Encoder ticks per motor turn.
pub const TICKS_PER_TURN: i32 = 4096;
/// Tick value at the middle of the position range (joint angle 0 with zero offset).
pub const CENTER_TICK: i32 = 2048;
/// Radians per tick.
pub const RAD_PER_TICK: f64 = TAU / TICKS_PER_TURN as f64;
/// Present/Goal Velocity unit: 0.229 rev/min, in rad/s.
pub const VELOCITY_UNIT_RAD_S: f64 = 0.229 * TAU / 60.0;
/// Present Current / Current Limit unit: 2.69 mA (XM430 and XM540), in amperes.
pub const CURRENT_UNIT_A: f64 = 0.00269;

/// How a joint angle relates to its servo's ticks:
/// `angle = direction · (ticks − 2048) · 2π/4096 + offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointCalibration {
    /// Joint angle (radians) when the servo reads the centre tick 2048.
    pub offset: f64,
    /// +1 or −1: whether the joint angle grows with the servo's ticks.
    pub direction: f64,
}

impl Default for JointCalibration {
    fn default() -> Self {
        Self {
            offset: 0.0,
            direction: 1.0,
        }
    }
}

impl JointCalibration {
    /// Joint angle in radians of a servo position.
    pub fn ticks_to_radians(&self, ticks: i32) -> f64 {
        self.direction * f64::from(ticks - CENTER_TICK) * RAD_PER_TICK + self.offset
    }

    /// Nearest servo position of a joint angle.
    pub fn radians_to_ticks(&self, angle: f64) -> i32 {
        let ticks = (angle - self.offset) / (self.direction * RAD_PER_TICK);
        CENTER_TICK + ticks.round() as i32
    }

    /// Joint velocity in rad/s of a Present Velocity value.
    pub fn velocity_to_rad_s(&self, raw: i32) -> f64 {
        self.direction * f64::from(raw) * VELOCITY_UNIT_RAD_S
    }

    /// Joint current in amperes (sign along the joint) of a Present Current value.
    pub fn current_to_amps(&self, raw: i16) -> f64 {
        self.direction * f64::from(raw) * CURRENT_UNIT_A
    }
}
