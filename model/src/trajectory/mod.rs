//! The 3D Scene Trajectory Denoiser (paper §3.2 and appendix): an encoder that binds VLM
//! features to the lifted front-view anchors, and a flow-matching decoder predicting per-step
//! 3D displacement increments `Δq_i^(t)` of every anchor over `H` future steps.
//!
//! Flow convention as in [`crate::flow`]: `τ = 0` is noise, `τ = 1` data. Increments are
//! normalised with [`DisplacementStats`] for flow matching and mapped back by `sample`.

pub mod attention;
pub mod config;
pub mod context;
pub mod decoder;
pub mod encoder;
pub mod geometry;
pub mod target;

use candle_core::{D, Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::layers::{Linear, linear};

pub use config::{DisplacementStats, LossWeights, TrajectoryConfig};
pub use context::TrajectoryContext;
pub use decoder::TrajectoryDecoder;
pub use encoder::TrajectoryEncoder;
pub use geometry::{KnnGraph, WindowPlan, bilinear_sample_grid};
pub use target::TrackTarget;

use crate::flow::{euler_sample, interpolate, target_velocity};

/// The 3D Scene Trajectory Denoiser.
#[derive(Clone, Debug)]
pub struct TrajectoryDenoiser {
    cfg: TrajectoryConfig,
    vlm_dim: usize,
    /// Projects `[V_g; E]` from the VLM width to the hidden width.
    global_proj: Linear,
    encoder: TrajectoryEncoder,
    decoder: TrajectoryDecoder,
}

impl TrajectoryDenoiser {
    /// Builds the denoiser for VLM features of width `vlm_dim`; parameters live under
    /// `global_proj`, `encoder` and `decoder` of `vb`.
    pub fn new(cfg: &TrajectoryConfig, vlm_dim: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate()
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let c = cfg.hidden_dim;
        Ok(Self {
            cfg: cfg.clone(),
            vlm_dim,
            global_proj: linear(vlm_dim, c, vb.pp("global_proj"))?,
            encoder: TrajectoryEncoder::new(
                c,
                cfg.encoder_layers,
                cfg.heads,
                cfg.ffn_mult,
                vlm_dim,
                vb.pp("encoder"),
            )?,
            decoder: TrajectoryDecoder::new(
                c,
                cfg.decoder_layers,
                cfg.heads,
                cfg.ffn_mult,
                cfg.horizon,
                vb.pp("decoder"),
            )?,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrajectoryConfig {
        &self.cfg
    }

    /// Hidden width `C` of scene tokens and decoder features.
    pub fn hidden_dim(&self) -> usize {
        self.cfg.hidden_dim
    }

    /// Future steps `H`.
    pub fn horizon(&self) -> usize {
        self.cfg.horizon
    }

    /// Encoder: anchors `(B,N,3)` in the base frame, anchor `uv (B,N,2)` in `[0,1]`, front-view
    /// patch features `(B,G,G,D_vlm)` and global tokens `[V_g; E]` `(B,M,D_vlm)` → context.
    ///
    /// Pass pooled visual tokens as `V_g` (not all patches): every one of the `N·H` decoder
    /// tokens attends to all `M`. The kNN graph and Morton windows are computed here from the
    /// given anchors.
    pub fn encode(
        &self,
        anchors: &Tensor,
        anchor_uv: &Tensor,
        front_patch_features: &Tensor,
        global_tokens: &Tensor,
    ) -> Result<TrajectoryContext> {
        let (b, n, three) = anchors.dims3()?;
        if three != 3 || anchor_uv.dims() != [b, n, 2] {
            candle_core::bail!(
                "trajectory encode: anchors {:?} / uv {:?}, expected (B, N, 3) / (B, N, 2)",
                anchors.dims(),
                anchor_uv.dims()
            );
        }
        let (fb, _, _, fd) = front_patch_features.dims4()?;
        let (gb, _, gd) = global_tokens.dims3()?;
        if fb != b || fd != self.vlm_dim || gb != b || gd != self.vlm_dim {
            candle_core::bail!(
                "trajectory encode: patch features {:?} / global tokens {:?}, expected \
                 ({b}, G, G, {v}) / ({b}, M, {v})",
                front_patch_features.dims(),
                global_tokens.dims(),
                v = self.vlm_dim
            );
        }
        let anchors = anchors.detach();
        let points = geometry::points_of(&anchors)?;
        for (bi, pts) in points.iter().enumerate() {
            if let Some(i) = pts.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
                candle_core::bail!(
                    "trajectory encode: anchor {i} of batch element {bi} is not finite: {:?}",
                    pts[i]
                );
            }
        }
        let centred = geometry::centre(&anchors)?;
        let graph = KnnGraph::new(&centred, self.cfg.knn_k)?;
        let descriptors = bilinear_sample_grid(front_patch_features, anchor_uv)?;
        let scene_tokens = self
            .encoder
            .forward(&centred, anchor_uv, &descriptors, &graph)?;
        let mut windows: Vec<WindowPlan> = Vec::new();
        for (order, shifted) in self.decoder.layouts() {
            if !windows
                .iter()
                .any(|p| p.order == order && (p.shift > 0) == shifted)
            {
                windows.push(WindowPlan::new(
                    &points,
                    self.cfg.morton_bits,
                    order,
                    self.cfg.window,
                    shifted,
                    anchors.device(),
                )?);
            }
        }
        Ok(TrajectoryContext {
            scene_tokens,
            unit_anchors: geometry::unit_cube_tensor(&anchors)?,
            anchors,
            global_tokens: self.global_proj.forward(global_tokens)?,
            windows,
        })
    }

    /// One decoder evaluation: normalised noisy increments `F_τ (B,N,H,3)`, `τ (B,)` →
    /// `(velocity (B,N,H,3), decoder features (B,N,H,C))`; the features are the final
    /// LayerNorm output right before the linear head (the motion tokens of §3.3).
    pub fn velocity(
        &self,
        f_tau: &Tensor,
        tau: &Tensor,
        ctx: &TrajectoryContext,
    ) -> Result<(Tensor, Tensor)> {
        self.decoder.forward(f_tau, tau, ctx)
    }

    /// Euler sampling from `noise (B,N,H,3)` in `steps` steps → metric displacement increments
    /// `(B,N,H,3)` (training normalisation inverted); `steps = 0` takes one step. Use
    /// [`integrate_trajectories`] for the future points.
    pub fn sample(&self, noise: &Tensor, ctx: &TrajectoryContext, steps: usize) -> Result<Tensor> {
        let f = euler_sample(noise, steps, |x, tau| Ok(self.velocity(x, tau, ctx)?.0))?;
        self.denormalise(&f)
    }

    /// Metric increments → normalised training coordinates `F = (Δq − mean)/std`.
    pub fn normalise(&self, increments: &Tensor) -> Result<Tensor> {
        let (mean, std) = self.stats(increments)?;
        increments.broadcast_sub(&mean)?.broadcast_div(&std)
    }

    /// Normalised coordinates → metric increments `Δq = F·std + mean`.
    pub fn denormalise(&self, f: &Tensor) -> Result<Tensor> {
        let (mean, std) = self.stats(f)?;
        f.broadcast_mul(&std)?.broadcast_add(&mean)
    }

    fn stats(&self, like: &Tensor) -> Result<(Tensor, Tensor)> {
        let s = &self.cfg.displacement;
        let dev = like.device();
        Ok((
            Tensor::new(&s.mean, dev)?.to_dtype(like.dtype())?,
            Tensor::new(&s.std, dev)?.to_dtype(like.dtype())?,
        ))
    }

    /// Per-entry loss weights `w_{i,t} = m_{i,t} · max(σ((‖Δq‖ − τ_w)·κ/τ_w)^γ, w_min)` from
    /// metric target increments `(B,N,H,3)` and a validity mask `(B,N,H)`.
    pub fn loss_weights(&self, target_increments: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let l = &self.cfg.loss;
        let magnitude = target_increments.detach().sqr()?.sum(D::Minus1)?.sqrt()?;
        let saliency = candle_nn::ops::sigmoid(
            &magnitude.affine(l.sharpness / l.motion_threshold, -l.sharpness)?,
        )?
        .powf(l.saliency_exponent)?
        .clamp(l.min_weight, f64::INFINITY)?;
        saliency.mul(&mask.to_dtype(saliency.dtype())?.detach())
    }

    /// Motion-weighted rectified-flow loss for metric target increments `(B,N,H,3)`, a
    /// validity mask `(B,N,H)` (1 valid, 0 excluded), noise `F_0 (B,N,H,3)` and flow times
    /// `τ (B,)`: `Σ w_{i,t} ‖u_θ(F_τ) − (F − F_0)‖² / max(Σ m, 1)`, a scalar.
    pub fn loss(
        &self,
        target_increments: &Tensor,
        mask: &Tensor,
        noise: &Tensor,
        tau: &Tensor,
        ctx: &TrajectoryContext,
    ) -> Result<Tensor> {
        let f = self.normalise(&target_increments.detach())?;
        let f_tau = interpolate(noise, &f, tau)?;
        let u_star = target_velocity(noise, &f)?;
        let (u, _) = self.velocity(&f_tau, tau, ctx)?;
        let err = (u - u_star)?.sqr()?.sum(D::Minus1)?;
        let w = self.loss_weights(target_increments, mask)?;
        let count = mask
            .to_dtype(err.dtype())?
            .sum_all()?
            .clamp(1.0, f64::INFINITY)?;
        (w * err)?.sum_all()?.div(&count)
    }
}

/// `q_i^(t) = q_i^(0) + Σ_{s≤t} Δq_i^(s)`: anchors `(B,N,3)`, increments `(B,N,H,3)` →
/// positions `(B,N,H,3)` at the `H` future steps.
pub fn integrate_trajectories(anchors: &Tensor, increments: &Tensor) -> Result<Tensor> {
    increments.cumsum(2)?.broadcast_add(&anchors.unsqueeze(2)?)
}
