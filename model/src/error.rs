//! The model crate's error type.

use thiserror::Error;

/// Errors of the GeomVLA model: invalid observations, configurations and tensor failures.
#[derive(Debug, Error)]
pub enum ModelError {
    /// An observation failed validation (what and why in the message).
    #[error("invalid observation: {0}")]
    InvalidObservation(String),
    /// A camera view cannot be lifted into 3D.
    #[error("cannot lift camera view `{view}`: {reason}")]
    Lifting {
        /// Name of the camera view.
        view: String,
        /// What went wrong.
        reason: String,
    },
    /// No grid point of a camera view has valid depth (the view cannot give 3D tokens).
    #[error("camera view `{view}` has no valid depth at any of its {points} grid points")]
    NoValidDepth {
        /// Name of the camera view.
        view: String,
        /// Grid points that were tried.
        points: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Result alias of the model crate.
pub type ModelResult<T> = std::result::Result<T, ModelError>;
