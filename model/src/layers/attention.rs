//! Multi-head scaled dot-product attention from basic ops (differentiable `ops::softmax`).

use candle_core::{D, Result, Tensor};

/// `(B, N, H·d)` → `(B, H, N, d)`, contiguous.
pub fn split_heads(x: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, n, c) = x.dims3()?;
    x.reshape((b, n, heads, c / heads))?
        .transpose(1, 2)?
        .contiguous()
}

/// `(B, H, N, d)` → `(B, N, H·d)`.
pub fn merge_heads(x: &Tensor) -> Result<Tensor> {
    let (b, h, n, d) = x.dims4()?;
    x.transpose(1, 2)?.contiguous()?.reshape((b, n, h * d))
}

/// `softmax(q kᵀ · scale + bias) v` for `q: (B, H, Nq, d)`, `k, v: (B, H, Nk, d)`.
///
/// `bias` broadcasts against the `(B, H, Nq, Nk)` scores: a learned relative-position bias, or
/// an additive mask with large negative values where attention is not allowed.
pub fn scaled_dot_product_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    bias: Option<&Tensor>,
    scale: f64,
) -> Result<Tensor> {
    use crate::profile::time;
    let scores = time("attention matmuls", || {
        super::blas::matmul(q, k, true)? * scale
    })?;
    let scores = match bias {
        Some(b) => scores.broadcast_add(b)?,
        None => scores,
    };
    // The fused kernel has no backward pass: only where no gradient is needed.
    let weights = time("softmax", || match scores.track_op() {
        true => candle_nn::ops::softmax(&scores, D::Minus1),
        false => candle_nn::ops::softmax_last_dim(&scores.contiguous()?),
    })?;
    time("attention matmuls", || {
        super::blas::matmul(&weights, v, false)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn rows_are_convex_combinations_and_gradients_flow() -> Result<()> {
        let dev = Device::Cpu;
        let q = Var::from_tensor(
            &Tensor::arange(0f32, 16.0, &dev)?
                .reshape((1, 1, 4, 4))?
                .cos()?,
        )?;
        let k = Tensor::arange(0f32, 24.0, &dev)?
            .reshape((1, 1, 6, 4))?
            .sin()?;
        // Constant values: any convex combination returns the constant.
        let v = Tensor::ones((1, 1, 6, 4), candle_core::DType::F32, &dev)?;
        let out = scaled_dot_product_attention(q.as_tensor(), &k, &v, None, 0.5)?;
        let err = (out - 1.0)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(err < 1e-6);
        let v2 = Tensor::arange(0f32, 24.0, &dev)?.reshape((1, 1, 6, 4))?;
        let loss = scaled_dot_product_attention(q.as_tensor(), &k, &v2, None, 0.5)?.sum_all()?;
        let g = loss
            .backward()?
            .get(q.as_tensor())
            .unwrap()
            .abs()?
            .sum_all()?;
        assert!(g.to_scalar::<f32>()? > 1e-4);
        let x = Tensor::arange(0f32, 24.0, &dev)?.reshape((1, 3, 8))?;
        let back = merge_heads(&split_heads(&x, 2)?)?;
        assert_eq!(back.to_vec3::<f32>()?, x.to_vec3::<f32>()?);
        Ok(())
    }
}
