//! Errors of the Dynamixel bus driver.

use thiserror::Error;

use super::packet::{ErrorCode, Instruction};

/// A failed bus transaction.
#[derive(Debug, Error)]
pub enum DxlError {
    /// The serial port itself failed (open, write, read other than a timeout).
    #[error("{port}: serial port error: {source}")]
    Io {
        port: String,
        #[source]
        source: std::io::Error,
    },
    /// Some servos gave no valid reply within the timeout, on every attempt.
    #[error(
        "{port}: no valid reply to {instruction:?} from servo id(s) {missing:?} after {attempts} attempt(s) ({detail})"
    )]
    NoReply {
        port: String,
        instruction: Instruction,
        missing: Vec<u8>,
        attempts: u32,
        /// What went wrong on the last attempt (timeout, CRC mismatch, …).
        detail: String,
    },
    /// A servo answered with an error number in its status packet.
    #[error("{port}: servo id {id} refused {instruction:?}: {}", code.describe())]
    Status {
        port: String,
        id: u8,
        instruction: Instruction,
        code: ErrorCode,
    },
    /// A servo answered with the wrong amount of data.
    #[error("{port}: servo id {id} sent a malformed reply to {instruction:?}: {detail}")]
    Malformed {
        port: String,
        id: u8,
        instruction: Instruction,
        detail: String,
    },
    /// The request itself is invalid (bad ID, empty list, wrong data size).
    #[error("invalid Dynamixel request: {0}")]
    InvalidRequest(String),
}

impl DxlError {
    /// Servo IDs the error is about (missing repliers or the refusing servo).
    pub fn ids(&self) -> Vec<u8> {
        match self {
            DxlError::NoReply { missing, .. } => missing.clone(),
            DxlError::Status { id, .. } | DxlError::Malformed { id, .. } => vec![*id],
            _ => Vec::new(),
        }
    }
}
