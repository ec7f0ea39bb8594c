//! Dynamixel X-series servos over Protocol 2.0: packets, the bus driver, the ALOHA2 rig
//! configuration, the [`DynamixelArm`] backend of [`crate::station::arm::Arm`], the ALOHA gripper
//! mapping, and an emulated bus for tests without hardware.

pub mod bus;
pub mod control_table;
pub mod crc;
pub mod emulated_servo;
pub mod emulator;
pub mod error;
pub mod packet;
pub mod rig;
pub mod servo_arm;
pub mod units;

pub use bus::{Bus, BusConfig, BusStats, PingReply};
pub use emulator::{EmulatedBus, EmulatedServo, EmulatorConfig, ServoFaults, servos_for_arm};
pub use error::DxlError;
pub use packet::{
    Decoder, ErrorCode, Frame, FrameError, Instruction, InstructionPacket, StatusError,
    StatusPacket,
};
pub use rig::{ArmConfig, FailurePolicy, JointConfig, JointMode, RigConfig, RigError, Role};
pub use servo_arm::{DynamixelArm, SafetyOutcome};
pub use units::JointCalibration;
