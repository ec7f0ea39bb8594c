//! Errors of building or running the policy.

use thiserror::Error;

use crate::config::ConfigError;
use crate::error::ModelError;

/// Errors of building or running the policy.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// The observation has another number of camera views than the model was built for.
    #[error("observation has {got} camera views, the `{preset}` model expects {expected}: {names}")]
    ViewCount {
        /// Views in the observation.
        got: usize,
        /// Views the model expects.
        expected: usize,
        /// Expected names, in order (the first is the front view).
        names: String,
        /// Preset name.
        preset: String,
    },
    /// The observation has another number of arms than the model controls.
    #[error(
        "observation has proprioception for {got} arms, the `{preset}` model controls {expected}"
    )]
    ArmCount {
        /// Arms in the observation.
        got: usize,
        /// Arms the model controls.
        expected: usize,
        /// Preset name.
        preset: String,
    },
    /// An image is too small for the patch or anchor grid.
    #[error(
        "camera view `{view}` is {width}x{height} pixels, smaller than the {grid}x{grid} grid it is lifted on"
    )]
    ImageTooSmall {
        /// View name.
        view: String,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
        /// Grid side.
        grid: usize,
    },
    /// No camera view has valid depth: there is no 3D token to act on.
    #[error("no camera view has valid depth ({views}): the step has no 3D token to act on")]
    NoDepth {
        /// The views, comma-separated.
        views: String,
    },
    /// A training target does not match the model's arms or horizon.
    #[error("action target: {0}")]
    Target(String),
    /// The observation is invalid (buffers, calibration, poses).
    #[error(transparent)]
    Observation(#[from] ModelError),
    /// The instruction cannot be tokenised.
    #[error("instruction: {0}")]
    Tokenizer(String),
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A tensor operation failed (or a weight is missing / mis-shaped).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
