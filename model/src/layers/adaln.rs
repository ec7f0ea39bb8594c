//! Adaptive-LayerNorm feed-forward block (DiT / 3D FlowMatch Actor style).
//!
//! `[scale, shift] = Linear(SiLU(c))` with the linear layer zero-initialised, so that at
//! initialisation the block is a plain pre-LN feed-forward: `x + FFN(LN(x)·(1+scale)+shift)`.

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::{LayerNorm, Linear, Mlp};

/// Feed-forward sub-block modulated by a conditioning vector `c: (B, cond_dim)`.
#[derive(Clone, Debug)]
pub struct AdaLnFfn {
    norm: LayerNorm,
    modulation: Linear,
    ffn: Mlp,
}

/// A linear layer whose weight and bias start at zero.
pub fn zero_linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let w = vb.get_with_hints((out_dim, in_dim), "weight", Init::Const(0.0))?;
    let b = vb.get_with_hints(out_dim, "bias", Init::Const(0.0))?;
    Ok(Linear::new(w, Some(b)))
}

impl AdaLnFfn {
    /// `dim` token width, `cond_dim` conditioning width, `ffn_dim` hidden width of the FFN.
    pub fn new(dim: usize, cond_dim: usize, ffn_dim: usize, vb: VarBuilder) -> Result<Self> {
        let ones = Tensor::ones(dim, DType::F32, vb.device())?.to_dtype(vb.dtype())?;
        Ok(Self {
            norm: LayerNorm::new(ones, None, 1e-6),
            modulation: zero_linear(cond_dim, 2 * dim, vb.pp("modulation"))?,
            ffn: Mlp::new(dim, ffn_dim, dim, vb.pp("ffn"))?,
        })
    }

    /// `x: (B, N, dim)`, `cond: (B, cond_dim)` → `(B, N, dim)` with the residual added.
    pub fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let m = self.modulation.forward(&cond.silu()?)?.unsqueeze(1)?;
        let dim = x.dim(D::Minus1)?;
        let scale = m.narrow(D::Minus1, 0, dim)?;
        let shift = m.narrow(D::Minus1, dim, dim)?;
        let h = self
            .norm
            .forward(x)?
            .broadcast_mul(&(scale + 1.0)?)?
            .broadcast_add(&shift)?;
        x + self.ffn.forward(&h)?
    }
}
