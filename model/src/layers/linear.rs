//! Linear layers over the last axis as one 2-D product: every leading axis is folded into the
//! rows, so forward and backward are single GEMMs ([`blas::linear`]) whatever the batch shape.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::blas;

/// `y = x·Wᵀ + b` over the last axis of `x`.
#[derive(Clone, Debug)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// From a `(out, in)` weight and an optional `(out)` bias.
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias }
    }

    /// The `(out, in)` weight.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }
}

/// A linear layer reading `weight` and `bias` from `vb`, initialised as `candle_nn::linear`.
pub fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let l = candle_nn::linear(in_dim, out_dim, vb)?;
    Ok(Linear::new(l.weight().clone(), l.bias().cloned()))
}

/// A linear layer without bias, initialised as `candle_nn::linear_no_bias`.
pub fn linear_no_bias(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let l = candle_nn::linear_no_bias(in_dim, out_dim, vb)?;
    Ok(Linear::new(l.weight().clone(), None))
}

/// `x·wᵀ (+ b)` over the last axis of `x` of any rank.
pub fn linear_flat(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let dims = x.dims();
    let last = dims[dims.len() - 1];
    let rows = x.elem_count() / last.max(1);
    let y = crate::profile::time("matmul (linear)", || {
        blas::linear(&x.reshape((rows, last))?, w, b)
    })?;
    let mut out_dims = dims.to_vec();
    *out_dims.last_mut().expect("rank ≥ 1") = y.dim(1)?;
    y.reshape(out_dims)
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        linear_flat(x, &self.weight, self.bias.as_ref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device, Var};

    /// Forward and every gradient equal candle's `Linear` on a rank-4 input (the trajectory
    /// decoder's shape), where candle broadcasts the weight over the batch axes.
    #[test]
    fn equals_candle_linear_with_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 5, 3, 7), &dev)?)?;
        let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 7), &dev)?)?;
        let b = Var::from_tensor(&Tensor::randn(0f32, 1.0, 4, &dev)?)?;
        let probe = Tensor::randn(0f32, 1.0, (2, 5, 3, 4), &dev)?;
        let ours = Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
        let theirs = candle_nn::Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
        let (yo, yt) = (ours.forward(x.as_tensor())?, theirs.forward(x.as_tensor())?);
        let max_diff = |a: &Tensor, b: &Tensor| -> Result<f32> {
            (a - b)?
                .abs()?
                .flatten_all()?
                .max(D::Minus1)?
                .to_scalar::<f32>()
        };
        assert!(max_diff(&yo, &yt)? < 1e-5);
        let go = (yo * &probe)?.sum_all()?.backward()?;
        let gt = (yt * &probe)?.sum_all()?.backward()?;
        for v in [&x, &w, &b] {
            let (a, b) = (go.get(v.as_tensor()), gt.get(v.as_tensor()));
            let (Some(a), Some(b)) = (a, b) else {
                panic!("a gradient is missing")
            };
            assert_eq!(a.dims(), b.dims());
            assert!(max_diff(a, b)? < 1e-4, "{}", max_diff(a, b)?);
        }
        // An input that tracks nothing gets no gradient computed for it.
        let plain = Tensor::randn(0f32, 1.0, (3, 7), &dev)?;
        let g = ours.forward(&plain)?.sum_all()?.backward()?;
        assert!(g.get(&plain).is_none() && g.get(w.as_tensor()).is_some());
        Ok(())
    }
}
