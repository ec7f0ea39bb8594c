//! Multi-head attention with learned projections, shared by the trajectory encoder and
//! decoder (built on [`crate::layers::scaled_dot_product_attention`]).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::layers::{
    Linear, linear, linear_no_bias, merge_heads, scaled_dot_product_attention, split_heads,
};

/// `W_o · Attn(W_q x, W_k y, W_v y)` with `heads` heads.
///
/// Query, key and value projections carry no bias: a key bias only shifts every logit of a
/// query by the same amount and would receive no gradient.
#[derive(Clone, Debug)]
pub struct MultiHeadAttention {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    heads: usize,
    scale: f64,
}

impl MultiHeadAttention {
    /// Query width `dim`, key/value input width `kv_dim`, output width `dim`.
    pub fn new(dim: usize, kv_dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            q: linear_no_bias(dim, dim, vb.pp("q"))?,
            k: linear_no_bias(kv_dim, dim, vb.pp("k"))?,
            v: linear_no_bias(kv_dim, dim, vb.pp("v"))?,
            o: linear(dim, dim, vb.pp("o"))?,
            heads,
            scale: 1.0 / ((dim / heads) as f64).sqrt(),
        })
    }

    /// Queries `x: (B, Nq, C)` attend to `y: (B, Nk, C_kv)`; `bias` broadcasts to
    /// `(B, heads, Nq, Nk)`.
    pub fn forward(&self, x: &Tensor, y: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let q = split_heads(&self.q.forward(x)?, self.heads)?;
        let k = split_heads(&self.k.forward(y)?, self.heads)?;
        let v = split_heads(&self.v.forward(y)?, self.heads)?;
        let out = scaled_dot_product_attention(&q, &k, &v, bias, self.scale)?;
        self.o.forward(&merge_heads(&out)?)
    }

    /// Number of heads.
    pub fn heads(&self) -> usize {
        self.heads
    }
}
