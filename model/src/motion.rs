//! Motion tokens and their fusion into the scene tokens.
//!
//! The trajectory decoder's intermediate tensor holds one feature per anchor and future step,
//! `(B, N, H, C)`. A learned temporal-attention query pools the `H` features of every anchor into
//! one motion token `z_i^m`; one geometry-aware cross-attention (3D RoPE on the scene positions
//! and the anchor positions) from the scene tokens into the motion tokens, with its residual
//! scaled by a zero-initialised learned scalar, gives the motion-aware scene tokens
//! `f_v^mot = f_v^lift + α·CrossAttn3D(f_v^lift, z^m)` — exactly `f_v^lift` at initialisation.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::layers::{
    Attention3d, LayerNorm, Linear, layer_norm, linear, merge_heads, scaled_dot_product_attention,
    split_heads,
};

/// Temporal query pooling and the geometry-aware motion→scene fusion.
#[derive(Clone, Debug)]
pub struct MotionFusion {
    pool_norm: LayerNorm,
    pool_query: Tensor,
    pool_k: Linear,
    pool_v: Linear,
    pool_heads: usize,
    out_proj: Linear,
    trace_embed: Option<Linear>,
    scene_norm: LayerNorm,
    motion_norm: LayerNorm,
    cross: Attention3d,
    residual_scale: Tensor,
}

impl MotionFusion {
    /// `traj_dim`: width of the decoder features; `scene_dim`: width of the scene tokens;
    /// `heads`: attention heads of the fusion; `trace_embed`: also build the embedding of
    /// denoised 3D traces (the "denoised trace" ablation).
    pub fn new(
        traj_dim: usize,
        scene_dim: usize,
        heads: usize,
        trace_embed: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let pool_heads = if traj_dim.is_multiple_of(heads) {
            heads
        } else {
            1
        };
        Ok(Self {
            pool_norm: layer_norm(traj_dim, 1e-6, vb.pp("pool_norm"))?,
            pool_query: vb.get_with_hints(
                (1, traj_dim),
                "pool_query",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            pool_k: linear(traj_dim, traj_dim, vb.pp("pool_k"))?,
            pool_v: linear(traj_dim, traj_dim, vb.pp("pool_v"))?,
            pool_heads,
            out_proj: linear(traj_dim, scene_dim, vb.pp("out_proj"))?,
            trace_embed: if trace_embed {
                Some(linear(3, traj_dim, vb.pp("trace_embed"))?)
            } else {
                None
            },
            scene_norm: layer_norm(scene_dim, 1e-6, vb.pp("scene_norm"))?,
            motion_norm: layer_norm(scene_dim, 1e-6, vb.pp("motion_norm"))?,
            cross: Attention3d::new(scene_dim, scene_dim, heads, vb.pp("cross"))?,
            residual_scale: vb.get_with_hints(1, "residual_scale", Init::Const(0.0))?,
        })
    }

    /// Pools decoder features `(B, N, H, C)` over the `H` steps → motion tokens `(B, N, D)`.
    pub fn pool(&self, decoder: &Tensor) -> Result<Tensor> {
        let (b, n, h, c) = decoder.dims4()?;
        let x = self.pool_norm.forward(&decoder.reshape((b * n, h, c))?)?;
        let k = split_heads(&self.pool_k.forward(&x)?, self.pool_heads)?;
        let v = split_heads(&self.pool_v.forward(&x)?, self.pool_heads)?;
        let q = split_heads(
            &self
                .pool_query
                .unsqueeze(0)?
                .broadcast_as((b * n, 1, c))?
                .contiguous()?,
            self.pool_heads,
        )?;
        let d = c / self.pool_heads;
        let pooled = scaled_dot_product_attention(&q, &k, &v, None, 1.0 / (d as f64).sqrt())?;
        let pooled = merge_heads(&pooled)?.reshape((b, n, c))?;
        self.out_proj.forward(&pooled)
    }

    /// Per-point features `(B, N, C)` (e.g. the trajectory encoder's output) → `(B, N, D)`.
    pub fn project_points(&self, points: &Tensor) -> Result<Tensor> {
        self.out_proj.forward(points)
    }

    /// Embeds denoised 3D trace offsets `(B, N, H, 3)` (metres, relative to each anchor) as
    /// decoder-like features `(B, N, H, C)`; only when built with `trace_embed`.
    pub fn embed_trace(&self, offsets: &Tensor) -> Result<Tensor> {
        match &self.trace_embed {
            Some(l) => l.forward(offsets),
            None => candle_core::bail!("this motion fusion was built without a trace embedding"),
        }
    }

    /// `f_v^mot = scene + α·CrossAttn3D(LN(scene) @ scene_positions, LN(motion) @ motion_positions)`.
    pub fn fuse(
        &self,
        scene: &Tensor,
        scene_positions: &Tensor,
        motion: &Tensor,
        motion_positions: &Tensor,
    ) -> Result<Tensor> {
        let rope = self.cross.rope();
        let attn = self.cross.forward(
            &self.scene_norm.forward(scene)?,
            &rope.tables(scene_positions)?,
            &self.motion_norm.forward(motion)?,
            &rope.tables(motion_positions)?,
        )?;
        scene + attn.broadcast_mul(&self.residual_scale)?
    }

    /// The learned residual scale `α` (zero at initialisation).
    pub fn residual_scale(&self) -> &Tensor {
        &self.residual_scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    #[test]
    fn fusion_is_the_identity_at_initialisation_but_trainable() -> Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let m = MotionFusion::new(
            16,
            24,
            4,
            true,
            VarBuilder::from_varmap(&vm, DType::F32, &dev),
        )?;
        let dec = Tensor::arange(0f32, (2 * 5 * 3 * 16) as f32, &dev)?
            .reshape((2, 5, 3, 16))?
            .sin()?;
        let motion = m.pool(&dec)?;
        assert_eq!(motion.dims(), &[2, 5, 24]);
        let trace = m.embed_trace(&Tensor::zeros((2, 5, 3, 3), DType::F32, &dev)?)?;
        assert_eq!(trace.dims(), &[2, 5, 3, 16]);
        let anchors = (Tensor::arange(0f32, 30.0, &dev)?.reshape((2, 5, 3))? * 0.1)?;
        let scene = Tensor::arange(0f32, (2 * 7 * 24) as f32, &dev)?
            .reshape((2, 7, 24))?
            .cos()?;
        let spos = (Tensor::arange(0f32, 42.0, &dev)?.reshape((2, 7, 3))? * 0.05)?;
        let fused = m.fuse(&scene, &spos, &motion, &anchors)?;
        assert_eq!(fused.to_vec3::<f32>()?, scene.to_vec3::<f32>()?);
        let grads = fused.sqr()?.sum_all()?.backward()?;
        let g = grads
            .get(m.residual_scale())
            .expect("α receives a gradient");
        assert!(g.abs()?.sum_all()?.to_scalar::<f32>()? > 0.0);
        Ok(())
    }
}
