//! Two-layer perceptron `Linear → SiLU → Linear` (all ops differentiable).
//!
//! SiLU rather than GELU: candle evaluates the tanh-GELU with scalar `tanhf`, which took a fifth
//! of the trajectory decoder's CPU time.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::{Linear, linear};

/// `fc2(silu(fc1(x)))` over the last dimension.
#[derive(Clone, Debug)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    /// `in_dim → hidden → out_dim`, parameters under `fc1` and `fc2`.
    pub fn new(in_dim: usize, hidden: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: linear(in_dim, hidden, vb.pp("fc1"))?,
            fc2: linear(hidden, out_dim, vb.pp("fc2"))?,
        })
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.silu()?)
    }
}
