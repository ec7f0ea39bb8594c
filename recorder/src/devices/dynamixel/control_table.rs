//! The X-series (XM430/XM540, as in the ViperX/WidowX arms of ALOHA2) Protocol 2.0 control
//! table: the fields this driver and the emulator use.

/// Whether the host may write a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    /// Read only.
    Read,
    /// Read and write.
    ReadWrite,
}

/// One control-table field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// Name as in the ROBOTIS e-manual.
    pub name: &'static str,
    pub address: u16,
    /// Size in bytes (1, 2 or 4, little endian).
    pub size: u16,
    pub access: Access,
}

impl Field {
    const fn new(name: &'static str, address: u16, size: u16, access: Access) -> Self {
        Self {
            name,
            address,
            size,
            access,
        }
    }

    /// True for EEPROM fields, writable only while torque is off.
    pub fn is_eeprom(&self) -> bool {
        self.address < EEPROM_END
    }
}

use Access::{Read as R, ReadWrite as RW};

/// First address after the EEPROM area.
pub const EEPROM_END: u16 = 64;

pub const MODEL_NUMBER: Field = Field::new("Model Number", 0, 2, R);
pub const MODEL_INFORMATION: Field = Field::new("Model Information", 2, 4, R);
pub const FIRMWARE_VERSION: Field = Field::new("Firmware Version", 6, 1, R);
pub const ID: Field = Field::new("ID", 7, 1, RW);
pub const BAUD_RATE: Field = Field::new("Baud Rate", 8, 1, RW);
pub const RETURN_DELAY_TIME: Field = Field::new("Return Delay Time", 9, 1, RW);
/// Bit 0: reverse direction (used on ALOHA2's shadow servos).
pub const DRIVE_MODE: Field = Field::new("Drive Mode", 10, 1, RW);
pub const OPERATING_MODE: Field = Field::new("Operating Mode", 11, 1, RW);
/// Shadow ID: a servo also executes packets addressed to this ID, without replying.
pub const SECONDARY_ID: Field = Field::new("Secondary(Shadow) ID", 12, 1, RW);
pub const PROTOCOL_TYPE: Field = Field::new("Protocol Type", 13, 1, RW);
pub const HOMING_OFFSET: Field = Field::new("Homing Offset", 20, 4, RW);
pub const MOVING_THRESHOLD: Field = Field::new("Moving Threshold", 24, 4, RW);
pub const TEMPERATURE_LIMIT: Field = Field::new("Temperature Limit", 31, 1, RW);
pub const MAX_VOLTAGE_LIMIT: Field = Field::new("Max Voltage Limit", 32, 2, RW);
pub const MIN_VOLTAGE_LIMIT: Field = Field::new("Min Voltage Limit", 34, 2, RW);
pub const PWM_LIMIT: Field = Field::new("PWM Limit", 36, 2, RW);
/// Unit 2.69 mA.
pub const CURRENT_LIMIT: Field = Field::new("Current Limit", 38, 2, RW);
pub const VELOCITY_LIMIT: Field = Field::new("Velocity Limit", 44, 4, RW);
pub const MAX_POSITION_LIMIT: Field = Field::new("Max Position Limit", 48, 4, RW);
pub const MIN_POSITION_LIMIT: Field = Field::new("Min Position Limit", 52, 4, RW);
pub const SHUTDOWN: Field = Field::new("Shutdown", 63, 1, RW);
pub const TORQUE_ENABLE: Field = Field::new("Torque Enable", 64, 1, RW);
pub const LED: Field = Field::new("LED", 65, 1, RW);
pub const STATUS_RETURN_LEVEL: Field = Field::new("Status Return Level", 68, 1, RW);
pub const REGISTERED_INSTRUCTION: Field = Field::new("Registered Instruction", 69, 1, R);
/// Bits: 0 input voltage, 2 overheating, 3 motor encoder, 4 electrical shock, 5 overload.
pub const HARDWARE_ERROR_STATUS: Field = Field::new("Hardware Error Status", 70, 1, R);
pub const VELOCITY_I_GAIN: Field = Field::new("Velocity I Gain", 76, 2, RW);
pub const VELOCITY_P_GAIN: Field = Field::new("Velocity P Gain", 78, 2, RW);
pub const POSITION_D_GAIN: Field = Field::new("Position D Gain", 80, 2, RW);
pub const POSITION_I_GAIN: Field = Field::new("Position I Gain", 82, 2, RW);
pub const POSITION_P_GAIN: Field = Field::new("Position P Gain", 84, 2, RW);
pub const GOAL_PWM: Field = Field::new("Goal PWM", 100, 2, RW);
pub const GOAL_CURRENT: Field = Field::new("Goal Current", 102, 2, RW);
pub const GOAL_VELOCITY: Field = Field::new("Goal Velocity", 104, 4, RW);
pub const PROFILE_ACCELERATION: Field = Field::new("Profile Acceleration", 108, 4, RW);
pub const PROFILE_VELOCITY: Field = Field::new("Profile Velocity", 112, 4, RW);
pub const GOAL_POSITION: Field = Field::new("Goal Position", 116, 4, RW);
pub const REALTIME_TICK: Field = Field::new("Realtime Tick", 120, 2, R);
pub const MOVING: Field = Field::new("Moving", 122, 1, R);
pub const MOVING_STATUS: Field = Field::new("Moving Status", 123, 1, R);
pub const PRESENT_PWM: Field = Field::new("Present PWM", 124, 2, R);
/// Signed, unit 2.69 mA.
pub const PRESENT_CURRENT: Field = Field::new("Present Current", 126, 2, R);
/// Signed, unit 0.229 rev/min.
pub const PRESENT_VELOCITY: Field = Field::new("Present Velocity", 128, 4, R);
/// Signed ticks, 4096 per turn.
pub const PRESENT_POSITION: Field = Field::new("Present Position", 132, 4, R);
pub const VELOCITY_TRAJECTORY: Field = Field::new("Velocity Trajectory", 136, 4, R);
pub const POSITION_TRAJECTORY: Field = Field::new("Position Trajectory", 140, 4, R);
pub const PRESENT_INPUT_VOLTAGE: Field = Field::new("Present Input Voltage", 144, 2, R);
pub const PRESENT_TEMPERATURE: Field = Field::new("Present Temperature", 146, 1, R);
pub const BACKUP_READY: Field = Field::new("Backup Ready", 147, 1, R);

/// Every field above, in address order (indirect addresses and beyond are not modelled).
pub const FIELDS: &[Field] = &[
    MODEL_NUMBER,
    MODEL_INFORMATION,
    FIRMWARE_VERSION,
    ID,
    BAUD_RATE,
    RETURN_DELAY_TIME,
    DRIVE_MODE,
    OPERATING_MODE,
    SECONDARY_ID,
    PROTOCOL_TYPE,
    HOMING_OFFSET,
    MOVING_THRESHOLD,
    TEMPERATURE_LIMIT,
    MAX_VOLTAGE_LIMIT,
    MIN_VOLTAGE_LIMIT,
    PWM_LIMIT,
    CURRENT_LIMIT,
    VELOCITY_LIMIT,
    MAX_POSITION_LIMIT,
    MIN_POSITION_LIMIT,
    SHUTDOWN,
    TORQUE_ENABLE,
    LED,
    STATUS_RETURN_LEVEL,
    REGISTERED_INSTRUCTION,
    HARDWARE_ERROR_STATUS,
    VELOCITY_I_GAIN,
    VELOCITY_P_GAIN,
    POSITION_D_GAIN,
    POSITION_I_GAIN,
    POSITION_P_GAIN,
    GOAL_PWM,
    GOAL_CURRENT,
    GOAL_VELOCITY,
    PROFILE_ACCELERATION,
    PROFILE_VELOCITY,
    GOAL_POSITION,
    REALTIME_TICK,
    MOVING,
    MOVING_STATUS,
    PRESENT_PWM,
    PRESENT_CURRENT,
    PRESENT_VELOCITY,
    PRESENT_POSITION,
    VELOCITY_TRAJECTORY,
    POSITION_TRAJECTORY,
    PRESENT_INPUT_VOLTAGE,
    PRESENT_TEMPERATURE,
    BACKUP_READY,
];

/// Size of the modelled control table in bytes.
pub const TABLE_SIZE: usize = 148;

/// The field containing `address`, if any.
pub fn field_at(address: u16) -> Option<&'static Field> {
    FIELDS
        .iter()
        .find(|f| (f.address..f.address + f.size).contains(&address))
}

/// One contiguous read covering Present Current, Velocity and Position (126..136).
pub const PRESENT_BLOCK_ADDRESS: u16 = PRESENT_CURRENT.address;
/// Length of [`PRESENT_BLOCK_ADDRESS`]'s block.
pub const PRESENT_BLOCK_LEN: u16 =
    PRESENT_POSITION.address + PRESENT_POSITION.size - PRESENT_CURRENT.address;

/// Operating Mode values (address 11).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OperatingMode {
    Current = 0,
    Velocity = 1,
    /// Position control within one turn (0–4095): the ALOHA arm joints.
    Position = 3,
    ExtendedPosition = 4,
    /// Position control with a current limit: ALOHA's follower gripper.
    CurrentBasedPosition = 5,
    Pwm = 16,
}

impl OperatingMode {
    /// Value written to Operating Mode.
    pub fn value(self) -> u8 {
        self as u8
    }

    /// Parses the register value.
    pub fn from_value(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Current,
            1 => Self::Velocity,
            3 => Self::Position,
            4 => Self::ExtendedPosition,
            5 => Self::CurrentBasedPosition,
            16 => Self::Pwm,
            _ => return None,
        })
    }
}

/// Human-readable list of the bits set in Hardware Error Status.
pub fn describe_hardware_error(bits: u8) -> String {
    const NAMES: [(u8, &str); 5] = [
        (0, "input voltage"),
        (2, "overheating"),
        (3, "motor encoder"),
        (4, "electrical shock"),
        (5, "overload"),
    ];
    let names: Vec<&str> = NAMES
        .iter()
        .filter(|(bit, _)| bits & (1 << bit) != 0)
        .map(|(_, n)| *n)
        .collect();
    if names.is_empty() {
        format!("hardware error status {bits:#04x}")
    } else {
        format!("hardware error status {bits:#04x} ({})", names.join(", "))
    }
}
