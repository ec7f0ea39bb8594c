//! One emulated X-series servo: its control table with the e-manual's access rules and a
//! simple motion model (see [`super::emulator`]).

use super::control_table::{self as ct, Access, Field, OperatingMode, TABLE_SIZE};
use super::packet::{ErrorCode, StatusError, StatusPacket};
use super::units::{TICKS_PER_TURN, VELOCITY_UNIT_RAD_S};

/// Injected faults of one servo.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServoFaults {
    /// The servo neither executes nor answers anything (unplugged, dead).
    pub silent: bool,
    /// Number of the servo's next replies sent with a corrupted CRC (`u32::MAX`: all).
    pub corrupt_replies: u32,
}

/// One emulated X-series servo.
#[derive(Clone, Debug)]
pub struct EmulatedServo {
    table: [u8; TABLE_SIZE],
    /// Present position with sub-tick precision.
    position: f64,
    /// Injected faults.
    pub faults: ServoFaults,
    /// Error number of the last write this servo refused (also for writes without reply).
    pub last_refusal: Option<ErrorCode>,
}

impl EmulatedServo {
    /// A servo with factory defaults, the given ID and model, at `position` ticks.
    pub fn new(id: u8, model_number: u16, position: i32) -> Self {
        let mut s = Self {
            table: [0; TABLE_SIZE],
            position: f64::from(position),
            faults: ServoFaults::default(),
            last_refusal: None,
        };
        s.set(ct::MODEL_NUMBER, u32::from(model_number));
        s.set(ct::FIRMWARE_VERSION, 48);
        s.set(ct::ID, u32::from(id));
        s.set(ct::BAUD_RATE, 3); // 1 Mbps
        s.set(ct::RETURN_DELAY_TIME, 250);
        s.set(
            ct::OPERATING_MODE,
            u32::from(OperatingMode::Position.value()),
        );
        s.set(ct::SECONDARY_ID, 255); // disabled
        s.set(ct::PROTOCOL_TYPE, 2);
        s.set(ct::TEMPERATURE_LIMIT, 80);
        s.set(ct::MAX_VOLTAGE_LIMIT, 160);
        s.set(ct::MIN_VOLTAGE_LIMIT, 95);
        s.set(ct::PWM_LIMIT, 885);
        s.set(ct::CURRENT_LIMIT, 1193);
        s.set(ct::VELOCITY_LIMIT, 200);
        s.set(ct::MAX_POSITION_LIMIT, (TICKS_PER_TURN - 1) as u32);
        s.set(ct::MIN_POSITION_LIMIT, 0);
        s.set(ct::SHUTDOWN, 52);
        s.set(ct::STATUS_RETURN_LEVEL, 2);
        s.set(ct::POSITION_P_GAIN, 800);
        s.set(ct::PRESENT_INPUT_VOLTAGE, 120);
        s.set(ct::PRESENT_TEMPERATURE, 30);
        s.set(ct::GOAL_POSITION, position as u32);
        s.sync_present(0.0);
        s
    }

    /// The servo's ID (control table address 7).
    pub fn id(&self) -> u8 {
        self.table[ct::ID.address as usize]
    }

    /// Raw value of a field (unsigned, little endian).
    pub fn get(&self, field: Field) -> u32 {
        let a = field.address as usize;
        super::bus::le_to_u32(&self.table[a..a + field.size as usize])
    }

    /// Sets a field directly, bypassing the access rules (test backdoor).
    pub fn set(&mut self, field: Field, value: u32) {
        let a = field.address as usize;
        let n = field.size as usize;
        self.table[a..a + n].copy_from_slice(&value.to_le_bytes()[..n]);
    }

    /// Whether Torque Enable is 1.
    pub fn torque_enabled(&self) -> bool {
        self.get(ct::TORQUE_ENABLE) == 1
    }

    /// Goal Position in ticks.
    pub fn goal_position(&self) -> i32 {
        self.get(ct::GOAL_POSITION) as i32
    }

    /// Present Position in ticks.
    pub fn present_position(&self) -> i32 {
        self.position.round() as i32
    }

    /// Moves the servo (as a hand moves a torque-off leader arm).
    pub fn set_present_position(&mut self, ticks: i32) {
        self.position = f64::from(ticks);
        self.sync_present(0.0);
    }

    /// Raises a hardware error (bits of Hardware Error Status): torque goes off and every
    /// reply carries the alert bit until a reboot.
    pub fn raise_hardware_error(&mut self, bits: u8) {
        self.set(ct::HARDWARE_ERROR_STATUS, u32::from(bits));
        self.set(ct::TORQUE_ENABLE, 0);
    }

    pub(super) fn secondary_id(&self) -> u8 {
        self.table[ct::SECONDARY_ID.address as usize]
    }

    pub(super) fn status(&self, code: Option<ErrorCode>, params: Vec<u8>) -> StatusPacket {
        StatusPacket {
            id: self.id(),
            error: StatusError {
                code,
                alert: self.get(ct::HARDWARE_ERROR_STATUS) != 0,
            },
            params,
        }
    }

    /// Advances the motion model by `dt` seconds at `default_speed` ticks/s (the motor's own
    /// speed), capped by Profile Velocity where it is set.
    pub(super) fn step(&mut self, dt: f64, default_speed: f64) {
        let goal = f64::from(self.goal_position());
        let mut velocity = 0.0;
        if self.torque_enabled() {
            let profile = self.get(ct::PROFILE_VELOCITY);
            let speed = if profile > 0 {
                (f64::from(profile) * VELOCITY_UNIT_RAD_S / std::f64::consts::TAU
                    * f64::from(TICKS_PER_TURN))
                .min(default_speed)
            } else {
                default_speed
            };
            let error = goal - self.position;
            let step = error.clamp(-speed * dt, speed * dt);
            self.position += step;
            if dt > 0.0 && step != 0.0 {
                velocity = step / dt;
            }
        }
        self.sync_present(velocity);
    }

    /// Writes Present Position/Velocity/Current from the motion state.
    fn sync_present(&mut self, velocity_ticks_s: f64) {
        self.set(ct::PRESENT_POSITION, self.position.round() as i32 as u32);
        let units = velocity_ticks_s / f64::from(TICKS_PER_TURN) * std::f64::consts::TAU
            / VELOCITY_UNIT_RAD_S;
        self.set(ct::PRESENT_VELOCITY, units.round() as i32 as u32);
        let current = if self.torque_enabled() {
            let limit = f64::from(self.get(ct::CURRENT_LIMIT));
            (0.5 * (f64::from(self.goal_position()) - self.position)).clamp(-limit, limit)
        } else {
            0.0
        };
        self.set(
            ct::PRESENT_CURRENT,
            u32::from(current.round() as i16 as u16),
        );
        self.set(ct::MOVING, u32::from(velocity_ticks_s != 0.0));
    }

    pub(super) fn read(&self, address: u16, len: u16) -> Result<Vec<u8>, ErrorCode> {
        let (a, n) = (address as usize, len as usize);
        if a + n > TABLE_SIZE {
            return Err(ErrorCode::Access);
        }
        Ok(self.table[a..a + n].to_vec())
    }

    /// A write from the host, with the servo's access rules.
    pub(super) fn write(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorCode> {
        let end = address as usize + data.len();
        if data.is_empty() || end > TABLE_SIZE {
            return Err(ErrorCode::Access);
        }
        let mut a = address;
        while (a as usize) < end {
            let field = ct::field_at(a).ok_or(ErrorCode::Access)?;
            if field.address != a || (field.address + field.size) as usize > end {
                return Err(ErrorCode::DataLength);
            }
            if field.access == Access::Read {
                return Err(ErrorCode::Access);
            }
            if field.is_eeprom() && self.torque_enabled() {
                return Err(ErrorCode::Access);
            }
            let off = (a - address) as usize;
            let value = super::bus::le_to_u32(&data[off..off + field.size as usize]);
            self.check_value(*field, value)?;
            a += field.size;
        }
        let torque_was_on = self.torque_enabled();
        self.table[address as usize..end].copy_from_slice(data);
        if !torque_was_on && self.torque_enabled() {
            self.set(ct::GOAL_POSITION, self.present_position() as u32);
        }
        Ok(())
    }

    fn check_value(&self, field: Field, value: u32) -> Result<(), ErrorCode> {
        let ok = match field {
            f if f == ct::TORQUE_ENABLE => {
                if value == 1 && self.get(ct::HARDWARE_ERROR_STATUS) != 0 {
                    return Err(ErrorCode::ResultFail);
                }
                value <= 1
            }
            f if f == ct::OPERATING_MODE => OperatingMode::from_value(value as u8).is_some(),
            f if f == ct::CURRENT_LIMIT => value <= 2047,
            f if f == ct::GOAL_POSITION => {
                let mode = OperatingMode::from_value(self.get(ct::OPERATING_MODE) as u8);
                if matches!(
                    mode,
                    Some(OperatingMode::Position | OperatingMode::CurrentBasedPosition)
                ) {
                    let v = value as i32;
                    if v < self.get(ct::MIN_POSITION_LIMIT) as i32
                        || v > self.get(ct::MAX_POSITION_LIMIT) as i32
                    {
                        return Err(ErrorCode::DataLimit);
                    }
                }
                true
            }
            _ => true,
        };
        if ok {
            Ok(())
        } else {
            Err(ErrorCode::DataRange)
        }
    }

    pub(super) fn reboot(&mut self) {
        self.set(ct::HARDWARE_ERROR_STATUS, 0);
        self.set(ct::TORQUE_ENABLE, 0);
        self.set(ct::GOAL_POSITION, self.present_position() as u32);
        self.sync_present(0.0);
    }
}
