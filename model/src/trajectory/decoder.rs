//! Flow-matching trajectory decoder: `Z⁰ = W_F F_τ + c_i + e_t + φ(τ)`, then blocks of
//! SerSpatial → Temporal → Cross([V_g; E]) → FFN (pre-LN, residual), and a linear head.
//!
//! Tokens are laid out `(B, N, H, C)`. SerSpatial serialises the anchors `q⁽⁰⁾` (the same
//! Morton order at every future step `t`, since future positions are what is being denoised),
//! attends within windows of `P` anchors and restores the anchor order; Temporal attends over
//! the `H` steps of each anchor; Cross lets all `N·H` tokens attend to `[V_g; E]`.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::attention::MultiHeadAttention;
use super::context::TrajectoryContext;
use super::geometry::WindowPlan;
use crate::flow::sinusoidal_embedding;
use crate::layers::{LayerNorm, Linear, Mlp, layer_norm, linear};
use crate::morton::AxisOrder;

const LN_EPS: f64 = 1e-5;

/// Window layout of decoder block `l`: the Morton order alternates `xyz`, `yxz` every block
/// and the half-window shift every two blocks, so four consecutive blocks see all four
/// combinations.
pub fn block_layout(l: usize) -> (AxisOrder, bool) {
    let order = if l.is_multiple_of(2) {
        AxisOrder::Xyz
    } else {
        AxisOrder::Yxz
    };
    (order, (l / 2) % 2 == 1)
}

/// One decoder block.
#[derive(Clone, Debug)]
struct DecoderBlock {
    norm_spatial: LayerNorm,
    /// Learned projection of the normalised anchor coordinates `q̂`, added before q/k/v.
    pos_spatial: Linear,
    spatial: MultiHeadAttention,
    norm_temporal: LayerNorm,
    temporal: MultiHeadAttention,
    norm_cross: LayerNorm,
    cross: MultiHeadAttention,
    norm_ffn: LayerNorm,
    ffn: Mlp,
    layout: (AxisOrder, bool),
}

impl DecoderBlock {
    fn new(l: usize, dim: usize, heads: usize, ffn_mult: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm_spatial: layer_norm(dim, LN_EPS, vb.pp("norm_spatial"))?,
            pos_spatial: linear(3, dim, vb.pp("pos_spatial"))?,
            spatial: MultiHeadAttention::new(dim, dim, heads, vb.pp("spatial"))?,
            norm_temporal: layer_norm(dim, LN_EPS, vb.pp("norm_temporal"))?,
            temporal: MultiHeadAttention::new(dim, dim, heads, vb.pp("temporal"))?,
            norm_cross: layer_norm(dim, LN_EPS, vb.pp("norm_cross"))?,
            cross: MultiHeadAttention::new(dim, dim, heads, vb.pp("cross"))?,
            norm_ffn: layer_norm(dim, LN_EPS, vb.pp("norm_ffn"))?,
            ffn: Mlp::new(dim, dim * ffn_mult, dim, vb.pp("ffn"))?,
            layout: block_layout(l),
        })
    }

    /// Serialised window attention over anchors at every future step.
    fn ser_spatial(
        &self,
        z: &Tensor,
        ctx: &TrajectoryContext,
        plan: &WindowPlan,
    ) -> Result<Tensor> {
        let (b, n, h, c) = z.dims4()?;
        let (w, p) = (plan.num_windows, plan.window);
        let pos = self.pos_spatial.forward(&ctx.unit_anchors)?.unsqueeze(2)?;
        let x = self.norm_spatial.forward(z)?.broadcast_add(&pos)?;
        let x = x
            .reshape((b * n, h * c))?
            .index_select(&plan.gather, 0)?
            .reshape((b, w, p, h, c))?
            .permute((0, 1, 3, 2, 4))?
            .contiguous()?
            .reshape((b * w * h, p, c))?;
        let bias = match &plan.mask {
            Some(m) => Some(
                m.unsqueeze(2)?
                    .broadcast_as((b, w, h, p, p))?
                    .contiguous()?
                    .reshape((b * w * h, 1, p, p))?,
            ),
            None => None,
        };
        let y = self.spatial.forward(&x, &x, bias.as_ref())?;
        y.reshape((b, w, h, p, c))?
            .permute((0, 1, 3, 2, 4))?
            .contiguous()?
            .reshape((b * w * p, h * c))?
            .index_select(&plan.scatter, 0)?
            .reshape((b, n, h, c))
    }

    fn forward(&self, z: &Tensor, ctx: &TrajectoryContext) -> Result<Tensor> {
        let (b, n, h, c) = z.dims4()?;
        let plan = ctx.window_plan(self.layout)?;
        let z = (z + self.ser_spatial(z, ctx, plan)?)?;
        let x = self.norm_temporal.forward(&z)?.reshape((b * n, h, c))?;
        let z = (&z + self.temporal.forward(&x, &x, None)?.reshape((b, n, h, c))?)?;
        let x = self.norm_cross.forward(&z)?.reshape((b, n * h, c))?;
        let y = self.cross.forward(&x, &ctx.global_tokens, None)?;
        let z = (&z + y.reshape((b, n, h, c))?)?;
        let f = self.ffn.forward(&self.norm_ffn.forward(&z)?)?;
        z + f
    }
}

/// The velocity network `u_θ(F_τ, τ, C)`.
#[derive(Clone, Debug)]
pub struct TrajectoryDecoder {
    /// `W_F`: embeds the noisy normalised increments.
    input: Linear,
    /// Learned future-time-step embedding `e_t`, `(H, C)`.
    step_embedding: Tensor,
    /// Flow-time embedding `φ(τ)` = MLP of the sinusoidal embedding.
    time_mlp: Mlp,
    blocks: Vec<DecoderBlock>,
    norm_out: LayerNorm,
    head: Linear,
    dim: usize,
}

impl TrajectoryDecoder {
    /// Decoder of width `dim` with `layers` blocks for horizon `horizon`.
    pub fn new(
        dim: usize,
        layers: usize,
        heads: usize,
        ffn_mult: usize,
        horizon: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            input: linear(3, dim, vb.pp("input"))?,
            step_embedding: vb.get_with_hints(
                (horizon, dim),
                "step_embedding",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            time_mlp: Mlp::new(dim, dim, dim, vb.pp("time_mlp"))?,
            blocks: (0..layers)
                .map(|l| DecoderBlock::new(l, dim, heads, ffn_mult, vb.pp(format!("blocks.{l}"))))
                .collect::<Result<_>>()?,
            norm_out: layer_norm(dim, LN_EPS, vb.pp("norm_out"))?,
            head: linear(dim, 3, vb.pp("head"))?,
            dim,
        })
    }

    /// Window layouts the blocks use (the context precomputes these plans).
    pub fn layouts(&self) -> Vec<(AxisOrder, bool)> {
        self.blocks.iter().map(|b| b.layout).collect()
    }

    /// `f_tau (B,N,H,3)`, `tau (B,)` → `(velocity (B,N,H,3), features (B,N,H,C))`, the
    /// features being the final-LayerNorm output the head reads.
    pub fn forward(
        &self,
        f_tau: &Tensor,
        tau: &Tensor,
        ctx: &TrajectoryContext,
    ) -> Result<(Tensor, Tensor)> {
        let (b, n, h, three) = f_tau.dims4()?;
        let (hz, _) = self.step_embedding.dims2()?;
        if three != 3 || h != hz || ctx.scene_tokens.dims() != [b, n, self.dim] {
            candle_core::bail!(
                "trajectory decoder: F_tau has shape {:?}, expected ({}, {}, {hz}, 3)",
                f_tau.dims(),
                ctx.scene_tokens.dim(0)?,
                ctx.scene_tokens.dim(1)?
            );
        }
        let phi = self
            .time_mlp
            .forward(&sinusoidal_embedding(tau, self.dim)?)?
            .reshape((b, 1, 1, self.dim))?;
        let mut z = self
            .input
            .forward(f_tau)?
            .broadcast_add(&ctx.scene_tokens.unsqueeze(2)?)?
            .broadcast_add(&self.step_embedding.reshape((1, 1, h, self.dim))?)?
            .broadcast_add(&phi)?;
        for block in &self.blocks {
            z = block.forward(&z, ctx)?;
        }
        let features = self.norm_out.forward(&z)?;
        let velocity = self.head.forward(&features)?;
        Ok((velocity, features))
    }
}
