//! Layer normalisation: candle's fused kernel where no gradient is needed, basic ops where one
//! is (the fused kernel drops gradients).

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

/// LayerNorm over the last dimension with learned `weight` and optional `bias`.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Option<Tensor>,
    eps: f64,
}

impl LayerNorm {
    /// Builds from explicit tensors (for loaders that map foreign names).
    pub fn new(weight: Tensor, bias: Option<Tensor>, eps: f64) -> Self {
        Self { weight, bias, eps }
    }
}

/// LayerNorm of width `dim` reading `weight` (init 1) and `bias` (init 0) from `vb`.
pub fn layer_norm(dim: usize, eps: f64, vb: VarBuilder) -> Result<LayerNorm> {
    let weight = vb.get_with_hints(dim, "weight", Init::Const(1.0))?;
    let bias = vb.get_with_hints(dim, "bias", Init::Const(0.0))?;
    Ok(LayerNorm::new(weight, Some(bias), eps))
}

impl Module for LayerNorm {
    /// Without gradients (inference, frozen layers) candle's fused kernel; with them the
    /// differentiable composition.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        crate::profile::time("layer norm", || {
            let tracked = x.track_op()
                || self.weight.track_op()
                || self.bias.as_ref().is_some_and(Tensor::track_op);
            match &self.bias {
                Some(b) if !tracked => {
                    candle_nn::ops::layer_norm(&x.contiguous()?, &self.weight, b, self.eps as f32)
                }
                _ => self.forward_ops(x),
            }
        })
    }
}

impl LayerNorm {
    fn forward_ops(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        let scaled = normed.broadcast_mul(&self.weight)?;
        match &self.bias {
            Some(b) => scaled.broadcast_add(b),
            None => Ok(scaled),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn matches_fused_kernel_and_carries_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(
            &Tensor::arange(0f32, 24.0, &dev)?
                .reshape((2, 3, 4))?
                .sin()?,
        )?;
        let w = Tensor::new(&[1.0f32, 2.0, 0.5, -1.0], &dev)?;
        let b = Tensor::new(&[0.1f32, 0.0, -0.2, 0.3], &dev)?;
        let ours = LayerNorm::new(w.clone(), Some(b.clone()), 1e-5).forward(x.as_tensor())?;
        let fused = candle_nn::ops::layer_norm(x.as_tensor(), &w, &b, 1e-5)?;
        let diff = (ours.clone() - fused)?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert!(diff < 1e-5, "diff {diff}");
        let weights = Tensor::arange(0f32, 24.0, &dev)?.reshape((2, 3, 4))?;
        let loss = (ours * weights)?.sum_all()?;
        let grads = loss.backward()?;
        let g = grads
            .get(x.as_tensor())
            .expect("gradient reaches the input");
        assert!(
            g.abs()?
                .sum_all()?
                .to_dtype(DType::F64)?
                .to_scalar::<f64>()?
                > 1e-3
        );
        Ok(())
    }
}
