//! Multi-head attention with 3D rotary position embeddings on queries and keys.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::{Linear, linear, merge_heads, scaled_dot_product_attention, split_heads};
use crate::rope3d::{Rope3d, RopeTables};

/// Geometry-aware attention: `softmax(R(p_q)q · (R(p_k)k)ᵀ/√d) v`, then an output projection.
#[derive(Clone, Debug)]
pub struct Attention3d {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    heads: usize,
    rope: Rope3d,
}

/// Keys (already rotated) and values split into heads, reusable across queries, with an
/// optional key mask.
#[derive(Clone, Debug)]
pub struct KeyValues {
    k: Tensor,
    v: Tensor,
    /// `(B, 1, 1, Nk)` additive bias: 0 for keys to attend to, [`MASKED_KEY_BIAS`] for keys
    /// to ignore.
    bias: Option<Tensor>,
}

/// Additive attention bias of a masked key: large enough that its softmax weight underflows
/// to exactly zero in f32, finite so that a fully masked row cannot produce NaN.
pub const MASKED_KEY_BIAS: f64 = -1e9;

impl KeyValues {
    /// These keys with the ones where `valid (B, Nk)` is 0 left out of every query's softmax
    /// (exactly: their weight is 0, so their keys and values cannot change the output).
    pub fn with_key_mask(mut self, valid: &Tensor) -> Result<Self> {
        let (b, _, nk, _) = self.k.dims4()?;
        if valid.dims() != [b, nk] {
            candle_core::bail!(
                "key mask has shape {:?}, expected ({b}, {nk})",
                valid.dims()
            );
        }
        let bias = valid
            .to_dtype(self.k.dtype())?
            .affine(-MASKED_KEY_BIAS, MASKED_KEY_BIAS)?
            .reshape((b, 1, 1, nk))?
            .detach();
        self.bias = Some(bias);
        Ok(self)
    }
}

impl Attention3d {
    /// Queries of width `dim`, keys/values read from tokens of width `kv_dim`, `heads` heads.
    pub fn new(dim: usize, kv_dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        if heads == 0 || !dim.is_multiple_of(heads) {
            candle_core::bail!("attention width {dim} is not divisible by {heads} heads");
        }
        Ok(Self {
            q: linear(dim, dim, vb.pp("q"))?,
            k: linear(kv_dim, dim, vb.pp("k"))?,
            v: linear(kv_dim, dim, vb.pp("v"))?,
            o: linear(dim, dim, vb.pp("o"))?,
            heads,
            rope: Rope3d::new(dim / heads)?,
        })
    }

    /// The rotary split used by this layer (to build tables of matching width).
    pub fn rope(&self) -> &Rope3d {
        &self.rope
    }

    /// Projects `(B, Nk, kv_dim)` context tokens into rotated keys and values.
    pub fn key_values(&self, ctx: &Tensor, tables: &RopeTables) -> Result<KeyValues> {
        let k = split_heads(&self.k.forward(ctx)?, self.heads)?;
        Ok(KeyValues {
            k: self.rope.apply(&k, tables)?,
            v: split_heads(&self.v.forward(ctx)?, self.heads)?,
            bias: None,
        })
    }

    /// Attends `(B, Nq, dim)` queries with their tables to precomputed keys/values (and
    /// their key mask).
    pub fn attend(&self, x: &Tensor, tables: &RopeTables, kv: &KeyValues) -> Result<Tensor> {
        let q = self
            .rope
            .apply(&split_heads(&self.q.forward(x)?, self.heads)?, tables)?;
        let d = q.dims()[3];
        let out = scaled_dot_product_attention(
            &q,
            &kv.k,
            &kv.v,
            kv.bias.as_ref(),
            1.0 / (d as f64).sqrt(),
        )?;
        self.o.forward(&merge_heads(&out)?)
    }

    /// Full attention of `x` (with `tables_q`) to `ctx` (with `tables_k`).
    pub fn forward(
        &self,
        x: &Tensor,
        tables_q: &RopeTables,
        ctx: &Tensor,
        tables_k: &RopeTables,
    ) -> Result<Tensor> {
        self.attend(x, tables_q, &self.key_values(ctx, tables_k)?)
    }
}
