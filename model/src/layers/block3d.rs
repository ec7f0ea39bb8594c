//! The geometry-aware transformer block shared by the action and joint-angle denoisers:
//! `x += CrossAttn3D(LN(x), ctx)`, `x += SelfAttn3D(LN(x))`, `x = adaLN-FFN(x; c)`.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::{AdaLnFfn, Attention3d, KeyValues, LayerNorm, layer_norm};
use crate::rope3d::{Rope3d, RopeTables};

/// One cross-attention / self-attention / adaLN-FFN block with 3D RoPE.
#[derive(Clone, Debug)]
pub struct GeometricBlock {
    cross_norm: LayerNorm,
    cross: Attention3d,
    self_norm: LayerNorm,
    self_attn: Attention3d,
    ffn: AdaLnFfn,
}

impl GeometricBlock {
    /// Tokens of width `dim` attending to context tokens of width `dim`; FFN width `ffn_dim`,
    /// conditioning width `cond_dim`.
    pub fn new(
        dim: usize,
        heads: usize,
        ffn_dim: usize,
        cond_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            cross_norm: layer_norm(dim, 1e-6, vb.pp("cross_norm"))?,
            cross: Attention3d::new(dim, dim, heads, vb.pp("cross"))?,
            self_norm: layer_norm(dim, 1e-6, vb.pp("self_norm"))?,
            self_attn: Attention3d::new(dim, dim, heads, vb.pp("self_attn"))?,
            ffn: AdaLnFfn::new(dim, cond_dim, ffn_dim, vb.pp("ffn"))?,
        })
    }

    /// Keys/values of the context for this block's cross-attention.
    pub fn context(&self, ctx: &Tensor, tables: &RopeTables) -> Result<KeyValues> {
        self.cross.key_values(ctx, tables)
    }

    /// Runs the block on `x: (B, T, dim)` placed by `tables`, conditioned on `cond: (B, cond)`.
    pub fn forward(
        &self,
        x: &Tensor,
        tables: &RopeTables,
        kv: &KeyValues,
        cond: &Tensor,
    ) -> Result<Tensor> {
        let x = (x + self
            .cross
            .attend(&self.cross_norm.forward(x)?, tables, kv)?)?;
        let n = self.self_norm.forward(&x)?;
        let x = (&x + self.self_attn.forward(&n, tables, &n, tables)?)?;
        self.ffn.forward(&x, cond)
    }
}

/// Keys and values, for every block, of a denoiser's context `[scene; anchored; language]`:
/// scene tokens and the anchored tokens (proprioception, or action tokens for the joint
/// denoiser) carry base-frame positions for the 3D RoPE, language tokens carry none.
/// `scene_valid (B, Ns)` (1 attend, 0 ignore) masks scene tokens without valid depth out of
/// every cross-attention; `None` attends to all.
pub fn geometric_context(
    blocks: &[GeometricBlock],
    rope: &Rope3d,
    (scene, scene_positions, scene_valid): (&Tensor, &Tensor, Option<&Tensor>),
    (anchored, anchored_positions): (&Tensor, &Tensor),
    language: &Tensor,
) -> Result<Vec<KeyValues>> {
    let (b, dtype, dev) = (scene.dim(0)?, scene.dtype(), scene.device());
    let ctx = Tensor::cat(&[scene, anchored, language], 1)?;
    let tables = rope
        .tables(scene_positions)?
        .cat(&rope.tables(anchored_positions)?)?
        .cat(&rope.identity_tables(b, language.dim(1)?, dtype, dev)?)?;
    let key_mask = match scene_valid {
        Some(valid) => {
            let rest = anchored.dim(1)? + language.dim(1)?;
            Some(Tensor::cat(
                &[valid.to_dtype(dtype)?, Tensor::ones((b, rest), dtype, dev)?],
                1,
            )?)
        }
        None => None,
    };
    blocks
        .iter()
        .map(|blk| {
            let kv = blk.context(&ctx, &tables)?;
            match &key_mask {
                Some(m) => kv.with_key_mask(m),
                None => Ok(kv),
            }
        })
        .collect()
}
