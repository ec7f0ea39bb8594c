//! Hyper-parameters of the 3D action denoiser.

use serde::{Deserialize, Serialize};

use super::mode::{ActionCodec, ActionMode, ActionNormalizer};
use crate::rope3d::RopeBand;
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
    /// What the network's translation and rotation heads predict (configurations written
    /// before this field existed predicted the velocity).
    #[serde(default)]
    pub prediction: FlowPrediction,
    /// Frequencies of the 3D RoPE of every attention in the denoiser (configurations written
    /// before this field existed used 3D FlowMatch Actor's default).
    #[serde(default)]
    pub rope: RopeBand,
    /// Whether the proprioception's positions enter the network in the action's normalised
    /// units (`normalizer`) rather than in metres. In metres a few centimetres are a few
    /// hundredths of an input, too small a change for a small network to learn from quickly.
    #[serde(default)]
    pub proprio_normalised: bool,
    /// Whether the conditioning tokens' base-frame positions (in the action's normalised
    /// units, as `proprio_normalised` puts the current pose) are also added to their features
    /// through a learned linear map (`context_position`). 3D RoPE puts a token's position in
    /// the attention scores only: what attention returns, a mix of values, then says how much
    /// of what was read but not where it is, so a chunk can only find a block by how strongly
    /// it attends to it. With this the values carry where each token is, and the offset from
    /// the tool to a block is a difference of two things the network reads. Not in 3D
    /// FlowMatch Actor (configurations written before this field existed have it off).
    #[serde(default)]
    pub context_positions: bool,
}

/// What a flow denoiser's heads output. Either way sampling integrates the same velocity
/// field `dx/dτ = u(x_τ, τ)`; they differ in what the network has to represent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowPrediction {
    /// The velocity `u = x₁ − x₀` itself, trained with the velocity MSE (the paper's loss).
    /// The heads must reproduce the unit-variance noise `x₀` to within the action's precision.
    #[default]
    Velocity,
    /// The clean chunk `x̂₁`, trained with `‖x̂₁ − x₁‖²`; the velocity is
    /// `(x̂₁ − x_τ) / (1 − τ)`. The network only has to know the action, not copy the noise
    /// through, which is what lets a small denoiser learn in a CPU budget.
    Data,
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
        self.rope.validate()?;
        self.normalizer.validate()
    }
}
