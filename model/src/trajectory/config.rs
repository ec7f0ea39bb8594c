//! Configuration of the 3D Scene Trajectory Denoiser (paper appendix, Table "Model
//! configurations").

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, ModelResult};

/// Weights of the motion-weighted rectified-flow loss,
/// `w = m · max(σ((‖Δq‖ − τ_w)·κ/τ_w)^γ, w_min)`.
///
/// The paper names these but gives no values; the defaults are ours.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    /// Motion-magnitude threshold `τ_w` in metres per step.
    pub motion_threshold: f64,
    /// Sigmoid sharpness `κ`.
    pub sharpness: f64,
    /// Saliency exponent `γ`.
    pub saliency_exponent: f64,
    /// Minimum weight `w_min` that keeps a loss on static points.
    pub min_weight: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            motion_threshold: 0.005,
            sharpness: 5.0,
            saliency_exponent: 1.0,
            min_weight: 0.1,
        }
    }
}

/// Per-axis affine normalisation of metric displacement increments, `F = (Δq − mean)/std`.
///
/// Replace the defaults by training-set statistics (saved with the checkpoint).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DisplacementStats {
    /// Mean increment per axis, metres.
    pub mean: [f32; 3],
    /// Standard deviation per axis, metres (must be positive).
    pub std: [f32; 3],
}

impl Default for DisplacementStats {
    fn default() -> Self {
        Self {
            mean: [0.0; 3],
            std: [0.01; 3],
        }
    }
}

/// Hyper-parameters of the 3D Scene Trajectory Denoiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryConfig {
    /// Hidden dimension `D` (= `C`) of encoder and decoder tokens.
    pub hidden_dim: usize,
    /// Local geometry-aware attention layers `L_enc` of the encoder.
    pub encoder_layers: usize,
    /// Decoder blocks (SerSpatial → Temporal → Cross → FFN).
    pub decoder_layers: usize,
    /// Attention heads (divides `hidden_dim`).
    pub heads: usize,
    /// Future steps `H` (paper: 15 steps of the 3× downsampled video).
    pub horizon: usize,
    /// Side of the front-view anchor grid the caller lifts with `lifting::lift_anchors`
    /// (paper: 20, i.e. `N = 400` anchors); the denoiser itself accepts any `N`.
    pub anchor_grid: usize,
    /// Neighbours `k` of the encoder's kNN graph (self included).
    pub knn_k: usize,
    /// Window size `P` of the serialised spatial attention.
    pub window: usize,
    /// Morton quantisation bit depth `d_q` per axis.
    pub morton_bits: u32,
    /// Euler steps callers pass to `TrajectoryDenoiser::sample` by default (the paper: a small
    /// number).
    pub flow_steps: usize,
    /// FFN expansion factor.
    pub ffn_mult: usize,
    /// Loss weights.
    pub loss: LossWeights,
    /// Displacement normalisation statistics.
    pub displacement: DisplacementStats,
}

impl TrajectoryConfig {
    fn preset(
        hidden_dim: usize,
        encoder_layers: usize,
        decoder_layers: usize,
        heads: usize,
    ) -> Self {
        Self {
            hidden_dim,
            encoder_layers,
            decoder_layers,
            heads,
            horizon: 15,
            anchor_grid: 20,
            knn_k: 16,
            window: 16,
            morton_bits: 10,
            flow_steps: 10,
            ffn_mult: 4,
            loss: LossWeights::default(),
            displacement: DisplacementStats::default(),
        }
    }

    /// CALVIN: hidden 512, 6 encoder / 8 decoder layers, 16 heads.
    pub fn calvin() -> Self {
        Self::preset(512, 6, 8, 16)
    }

    /// LIBERO: hidden 384, 6 / 8 layers, 8 heads.
    pub fn libero() -> Self {
        Self::preset(384, 6, 8, 8)
    }

    /// RoboTwin2.0: hidden 320, 6 / 8 layers, 8 heads.
    pub fn robotwin() -> Self {
        Self::preset(320, 6, 8, 8)
    }

    /// Real-world: hidden 128, 4 / 8 layers, 8 heads.
    pub fn real_world() -> Self {
        Self::preset(128, 4, 8, 8)
    }

    /// The `sim` preset, sized to train on a 2-core CPU at the paper's geometry: 20×20 anchors,
    /// H = 15; hidden 48, 1 encoder / 2 decoder layers, 4 heads, 8 neighbours, 5 flow steps.
    pub fn sim() -> Self {
        Self {
            knn_k: 8,
            flow_steps: 5,
            ffn_mult: 2,
            ..Self::preset(48, 1, 2, 4)
        }
    }

    /// A small configuration for tests: hidden 32, 1 / 2 layers, 4 heads, 4×4 anchors, H = 4.
    pub fn tiny() -> Self {
        Self {
            hidden_dim: 32,
            encoder_layers: 1,
            decoder_layers: 2,
            heads: 4,
            horizon: 4,
            anchor_grid: 4,
            knn_k: 4,
            window: 4,
            morton_bits: 8,
            flow_steps: 3,
            ffn_mult: 2,
            loss: LossWeights::default(),
            displacement: DisplacementStats::default(),
        }
    }

    /// Number of anchors `N = anchor_grid²`.
    pub fn num_anchors(&self) -> usize {
        self.anchor_grid * self.anchor_grid
    }

    /// Checks that sizes are positive and consistent.
    pub fn validate(&self) -> ModelResult<()> {
        let bad = |m: String| Err(ModelError::InvalidConfig(format!("trajectory: {m}")));
        for (name, v) in [
            ("hidden_dim", self.hidden_dim),
            ("heads", self.heads),
            ("horizon", self.horizon),
            ("anchor_grid", self.anchor_grid),
            ("knn_k", self.knn_k),
            ("window", self.window),
            ("ffn_mult", self.ffn_mult),
        ] {
            if v == 0 {
                return bad(format!("{name} must be positive"));
            }
        }
        if !self.hidden_dim.is_multiple_of(self.heads) {
            return bad(format!(
                "hidden_dim {} is not divisible by heads {}",
                self.hidden_dim, self.heads
            ));
        }
        if self.morton_bits == 0 || self.morton_bits > crate::morton::MAX_BITS {
            return bad(format!(
                "morton_bits {} outside 1..={}",
                self.morton_bits,
                crate::morton::MAX_BITS
            ));
        }
        if self
            .displacement
            .std
            .iter()
            .any(|s| !(s.is_finite() && *s > 0.0))
        {
            return bad(format!(
                "displacement std {:?} must be positive",
                self.displacement.std
            ));
        }
        let l = &self.loss;
        let threshold_ok = l.motion_threshold.is_finite() && l.motion_threshold > 0.0;
        let min_ok = l.min_weight.is_finite() && l.min_weight >= 0.0;
        if !threshold_ok || !min_ok {
            return bad(format!(
                "loss motion_threshold {} must be > 0 and min_weight {} >= 0",
                l.motion_threshold, l.min_weight
            ));
        }
        Ok(())
    }
}
