//! Layer normalisation: candle's fused kernel where no gradient is needed, a row kernel with
//! its own backward pass where one is (f32 on the CPU), basic ops elsewhere. The composed
//! version's backward sums the broadcast weight and bias gradients element by element.

use candle_core::{CpuStorage, CustomOp3, D, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

use super::fast_path::{contiguous_f32, f32_cpu};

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
                _ if f32_cpu(&[x, &self.weight]) => self.forward_rows(x),
                _ => self.forward_ops(x),
            }
        })
    }
}

impl LayerNorm {
    /// The row kernel with its backward pass.
    fn forward_rows(&self, x: &Tensor) -> Result<Tensor> {
        let c = x.dim(D::Minus1)?;
        let bias = match &self.bias {
            Some(b) => b.contiguous()?,
            None => self.weight.zeros_like()?.detach(),
        };
        let rows = x.contiguous()?.reshape(((), c))?;
        let y = rows.apply_op3(&self.weight.contiguous()?, &bias, RowNorm { eps: self.eps })?;
        y.reshape(x.shape())
    }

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

/// `(x - mean) / sqrt(var + eps) · w + b` over the rows of a contiguous `(m, C)` matrix.
struct RowNorm {
    eps: f64,
}

/// A row's mean and `1 / sqrt(var + eps)`.
fn row_stats(row: &[f32], eps: f64) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = row.iter().sum::<f32>() / n;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps as f32).sqrt())
}

impl CustomOp3 for RowNorm {
    fn name(&self) -> &'static str {
        "layer-norm-rows"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, c) = xl.shape().dims2()?;
        let x = contiguous_f32(xs, xl, "layer norm: input")?;
        let w = contiguous_f32(ws, wl, "layer norm: weight")?;
        let b = contiguous_f32(bs, bl, "layer norm: bias")?;
        if w.len() != c || b.len() != c {
            candle_core::bail!(
                "layer norm: {} weights, {} biases for width {c}",
                w.len(),
                b.len()
            )
        }
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(c)
            .zip(x.par_chunks(c))
            .for_each(|(o, row)| {
                let (mean, inv) = row_stats(row, self.eps);
                for (((o, v), w), b) in o.iter_mut().zip(row).zip(w).zip(b) {
                    *o = (v - mean) * inv * w + b;
                }
            });
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let m = x.dim(0)?;
        let all = g.contiguous()?.apply_op3_no_bwd(
            &x.contiguous()?,
            &w.contiguous()?,
            &RowNormBackward { eps: self.eps },
        )?;
        let gx = x.track_op().then(|| all.narrow(0, 0, m)).transpose()?;
        let gw = w.track_op().then(|| all.get(m)).transpose()?;
        let gb = b.track_op().then(|| all.get(m + 1)).transpose()?;
        Ok((gx, gw, gb))
    }
}

/// The gradients of [`RowNorm`] from `(g, x, w)`: `(m + 2, C)` rows, the input gradient's `m`
/// rows, then the weight's and the bias's.
struct RowNormBackward {
    eps: f64,
}

impl CustomOp3 for RowNormBackward {
    fn name(&self) -> &'static str {
        "layer-norm-rows-backward"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (m, c) = xl.shape().dims2()?;
        let g = contiguous_f32(gs, gl, "layer norm backward: gradient")?;
        let x = contiguous_f32(xs, xl, "layer norm backward: input")?;
        let w = contiguous_f32(ws, wl, "layer norm backward: weight")?;
        if g.len() != x.len() || w.len() != c {
            candle_core::bail!("layer norm backward: operands do not match ({m}×{c})")
        }
        let mut out = vec![0f32; (m + 2) * c];
        let (dx, dwb) = out.split_at_mut(m * c);
        let (dw, db) = dwb.split_at_mut(c);
        let n = c as f32;
        for ((dxr, gr), xr) in dx
            .chunks_exact_mut(c)
            .zip(g.chunks_exact(c))
            .zip(x.chunks_exact(c))
        {
            let (mean, inv) = row_stats(xr, self.eps);
            // With x̂ = (x - mean)·inv and gŵ = g·w:
            // dx = inv · (gŵ - mean(gŵ) - x̂ · mean(gŵ · x̂)).
            let (mut s1, mut s2) = (0f32, 0f32);
            for ((gv, xv), wv) in gr.iter().zip(xr).zip(w) {
                let xh = (xv - mean) * inv;
                let gw = gv * wv;
                s1 += gw;
                s2 += gw * xh;
            }
            let (s1, s2) = (s1 / n, s2 / n);
            for ((((d, gv), xv), wv), (dwv, dbv)) in dxr
                .iter_mut()
                .zip(gr)
                .zip(xr)
                .zip(w)
                .zip(dw.iter_mut().zip(db.iter_mut()))
            {
                let xh = (xv - mean) * inv;
                *d = inv * (gv * wv - s1 - xh * s2);
                *dwv += gv * xh;
                *dbv += gv;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((m + 2, c))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    /// The row kernel's forward and gradients equal the composed ops', with and without bias.
    #[test]
    fn row_kernel_equals_the_composed_ops() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 5, 7), &dev)?)?;
        let w = Var::from_tensor(&Tensor::randn(1f32, 0.5, 7, &dev)?)?;
        let b = Var::from_tensor(&Tensor::randn(0f32, 0.5, 7, &dev)?)?;
        let probe = Tensor::randn(0f32, 1.0, (3, 5, 7), &dev)?;
        for bias in [Some(b.as_tensor().clone()), None] {
            let ln = LayerNorm::new(w.as_tensor().clone(), bias.clone(), 1e-5);
            let (yr, yo) = (
                ln.forward_rows(x.as_tensor())?,
                ln.forward_ops(x.as_tensor())?,
            );
            let max = |t: Tensor| t.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>();
            assert!(max((&yr - &yo)?)? < 1e-5);
            let gr = (yr * &probe)?.sum_all()?.backward()?;
            let go = (yo * &probe)?.sum_all()?.backward()?;
            let mut checked = vec![x.as_tensor(), w.as_tensor()];
            if bias.is_some() {
                checked.push(b.as_tensor());
            } else {
                assert!(gr.get(b.as_tensor()).is_none());
            }
            for t in checked {
                let (Some(a), Some(o)) = (gr.get(t), go.get(t)) else {
                    panic!("a gradient is missing")
                };
                assert!(max((a - o)?)? < 1e-4, "{}", max((a - o)?)?);
            }
        }
        Ok(())
    }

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
