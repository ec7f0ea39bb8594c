//! The 3D action denoiser: a rectified-flow policy over end-effector action chunks whose tokens
//! carry 3D positions, conditioned on motion-aware scene tokens, language and proprioception.

pub mod config;
pub mod denoiser;
pub mod mode;

pub use config::{ActionConfig, FlowPrediction};
pub use denoiser::{
    ActionConditioning, ActionContext, ActionDenoiser, ActionLoss, ActionSample, PROPRIO_DIM,
    VelocityOutput, bce_with_logits, proprio_features,
};
pub use mode::{ActionCodec, ActionMode, ActionNormalizer, BOUNDS_MARGIN_M};
