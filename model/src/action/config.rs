//! Hyper-parameters of the 3D action denoiser.

use serde::{Deserialize, Serialize};

use super::mode::{ActionCodec, ActionMode, ActionNormalizer};
use crate::rotation::RotationFormat;

/// Size and output format of the 3D action denoiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionConfig {
    /// Token width.
    pub hidden_dim: usize,
    /// Shared geometry-aware blocks (cross-attn, self-attn, adaLN-FFN).
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Hidden width of each feed-forward.
    pub ffn_dim: usize,
    /// Actions per arm predicted per policy query.
    pub horizon: usize,
    /// Number of arms (1 single-arm, 2 bimanual).
    pub arms: usize,
    /// Rotation representation of the action vector.
    pub rotation: RotationFormat,
    /// Absolute or relative actions.
    pub mode: ActionMode,
    /// Translation bounds of the training set (widened by 0.04 m).
    pub normalizer: ActionNormalizer,
    /// Euler steps of the rectified flow at inference.
    pub inference_steps: usize,
}

impl ActionConfig {
    /// Action tokens per chunk: `arms × horizon` (arm-major).
    pub fn tokens(&self) -> usize {
        self.arms * self.horizon
    }

    /// Channels of one action token: translation + rotation.
    pub fn action_dim(&self) -> usize {
        3 + self.rotation.dim()
    }

    /// Pose ↔ action-vector converter for this configuration.
    pub fn codec(&self) -> ActionCodec {
        ActionCodec {
            mode: self.mode,
            rotation: self.rotation,
            normalizer: self.normalizer,
        }
    }

    /// Error text for an inconsistent configuration.
    pub fn validate(&self) -> Result<(), String> {
        if self.heads == 0 || !self.hidden_dim.is_multiple_of(self.heads) {
            return Err(format!(
                "action hidden_dim {} is not divisible by {} heads",
                self.hidden_dim, self.heads
            ));
        }
        if self.hidden_dim / self.heads < 6 {
            return Err(format!(
                "action head width {} is below the 6 channels 3D RoPE needs",
                self.hidden_dim / self.heads
            ));
        }
        if self.horizon == 0 || self.arms == 0 || self.layers == 0 {
            return Err("action horizon, arms and layers must be positive".into());
        }
        self.normalizer.validate()
    }
}
