//! Inference linears with the op after them fused in: `gelu(x·wᵀ + b)` (an MLP's first layer)
//! and `r + x·wᵀ + b` (a residual branch's last layer), as candle custom ops without a
//! backward pass.
//!
//! Composed, each is a GEMM into a fresh buffer, then a second full pass that allocates
//! another buffer for the GELU or the residual add. Fused, the output buffer starts as the
//! bias rows (or the residual plus the bias), the GEMM accumulates into it, and the GELU runs
//! in place: one buffer and one pass fewer. Where anything tracks a gradient, or the tensors
//! are not f32 on the CPU, the composed ops run.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Storage, Tensor};
use rayon::prelude::*;

use super::blas::{linear_rows, sgemm};
use super::fast_path::{contiguous_f32, untracked_f32_cpu};
use super::gelu::{gelu_erf, gelu_in_place};
use super::linear::linear_flat;

/// Output rows per rayon task when the bias is added to the residual.
const ROWS_PER_TASK: usize = 64;

/// The bias of a fused op, read under its storage lock: `n` values, or `None`.
fn with_bias<T>(
    bias: Option<&Tensor>,
    n: usize,
    f: impl FnOnce(Option<&[f32]>) -> Result<T>,
) -> Result<T> {
    let Some(b) = bias else { return f(None) };
    let (storage, layout) = b.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("fused linear: the bias is not on the CPU")
    };
    let data = contiguous_f32(cpu, layout, "fused linear: bias")?;
    if data.len() != n {
        candle_core::bail!("fused linear: {} biases for {n} outputs", data.len())
    }
    f(Some(data))
}

/// A fused op's input `x (…, k)` folded into rows and its weight `w (n, k)`: both as
/// contiguous f32 data, `(m, k, n)`, and the output's shape.
struct Operands<'a> {
    x: &'a [f32],
    w: &'a [f32],
    dims: (usize, usize, usize),
    shape: Shape,
}

fn operands<'a>(
    (xs, xl): (&'a CpuStorage, &Layout),
    (ws, wl): (&'a CpuStorage, &Layout),
) -> Result<Operands<'a>> {
    let (n, k) = wl.shape().dims2()?;
    let x_dims = xl.shape().dims();
    if x_dims.last() != Some(&k) {
        candle_core::bail!("fused linear: input {x_dims:?} for a ({n}, {k}) weight")
    }
    let mut out = x_dims.to_vec();
    if let Some(d) = out.last_mut() {
        *d = n;
    }
    Ok(Operands {
        x: contiguous_f32(xs, xl, "fused linear: input")?,
        w: contiguous_f32(ws, wl, "fused linear: weight")?,
        dims: (xl.shape().elem_count() / k.max(1), k, n),
        shape: Shape::from(out),
    })
}

/// `gelu(x·wᵀ + b)`: operands `x (…, k)`, `w (n, k)`.
struct LinearGelu {
    bias: Option<Tensor>,
}

impl CustomOp2 for LinearGelu {
    fn name(&self) -> &'static str {
        "linear-gelu"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = operands((xs, xl), (ws, wl))?;
        let mut out = with_bias(self.bias.as_ref(), op.dims.2, |b| {
            linear_rows(op.x, op.w, b, op.dims)
        })?;
        gelu_in_place(&mut out);
        Ok((CpuStorage::F32(out), op.shape))
    }
}

/// `r + x·wᵀ + b`: operands `x (…, k)`, `w (n, k)`, `r` of the output's shape.
struct LinearResidual {
    bias: Option<Tensor>,
}

impl CustomOp3 for LinearResidual {
    fn name(&self) -> &'static str {
        "linear-residual"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        rs: &CpuStorage,
        rl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = operands((xs, xl), (ws, wl))?;
        let (m, k, n) = op.dims;
        if rl.shape() != &op.shape {
            candle_core::bail!(
                "fused linear: residual {:?} for an output {:?}",
                rl.shape().dims(),
                op.shape.dims()
            )
        }
        let mut out = contiguous_f32(rs, rl, "fused linear: residual")?.to_vec();
        with_bias(self.bias.as_ref(), n, |b| {
            if let Some(b) = b {
                out.par_chunks_mut(n * ROWS_PER_TASK).for_each(|rows| {
                    for row in rows.chunks_exact_mut(n) {
                        for (o, v) in row.iter_mut().zip(b) {
                            *o += v;
                        }
                    }
                });
            }
            Ok(())
        })?;
        debug_assert_eq!(out.len(), m * n);
        sgemm(op.x, op.w, &mut out, (m, k, n), true, 1.0)?;
        Ok((CpuStorage::F32(out), op.shape))
    }
}

/// `gelu(x·wᵀ + b)` over the last axis of `x` (the exact GELU of [`gelu_erf`]).
pub fn linear_gelu(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let mut ts = vec![x, w];
    ts.extend(b);
    if !untracked_f32_cpu(&ts) {
        let y = linear_flat(x, w, b)?;
        return crate::profile::time("gelu", || gelu_erf(&y));
    }
    let op = LinearGelu {
        bias: b.map(Tensor::contiguous).transpose()?,
    };
    crate::profile::time("matmul (linear) + gelu", || {
        x.contiguous()?.apply_op2_no_bwd(&w.contiguous()?, &op)
    })
}

/// `residual + x·wᵀ + b` over the last axis of `x`; `residual` has the output's shape.
pub fn linear_residual(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    residual: &Tensor,
) -> Result<Tensor> {
    let mut ts = vec![x, w, residual];
    ts.extend(b);
    if !untracked_f32_cpu(&ts) {
        let y = linear_flat(x, w, b)?;
        return crate::profile::time("residual adds", || residual + y);
    }
    let op = LinearResidual {
        bias: b.map(Tensor::contiguous).transpose()?,
    };
    crate::profile::time("matmul (linear) + residual", || {
        x.contiguous()?
            .apply_op3_no_bwd(&w.contiguous()?, &residual.contiguous()?, &op)
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::{D, Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(D::Minus1)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// Both fused linears equal the composed ops (linear, then GELU or the residual add) on a
    /// rank-4 input, with and without a bias.
    #[test]
    fn the_fused_linears_equal_the_composed_ops() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (2, 5, 3, 7), &dev).unwrap();
        let w = Tensor::randn(0f32, 1.0, (4, 7), &dev).unwrap();
        let b = Tensor::randn(0f32, 1.0, 4, &dev).unwrap();
        let r = Tensor::randn(0f32, 1.0, (2, 5, 3, 4), &dev).unwrap();
        for b in [Some(&b), None] {
            let composed = gelu_erf(&linear_flat(&x, &w, b).unwrap()).unwrap();
            let got = linear_gelu(&x, &w, b).unwrap();
            assert_eq!(got.dims(), composed.dims());
            assert!(max_diff(&got, &composed) < 1e-5);
            let composed = (&r + linear_flat(&x, &w, b).unwrap()).unwrap();
            let got = linear_residual(&x, &w, b, &r).unwrap();
            assert_eq!(got.dims(), composed.dims());
            assert!(max_diff(&got, &composed) < 1e-5);
        }
        // The residual is read, not written: the caller's tensor keeps its values.
        let before: Vec<f32> = r.flatten_all().unwrap().to_vec1().unwrap();
        linear_residual(&x, &w, Some(&b), &r).unwrap();
        assert_eq!(before, r.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        // A residual of another shape is an error, not a wrong sum.
        let wrong = Tensor::zeros((2, 5, 3, 5), candle_core::DType::F32, &dev).unwrap();
        assert!(linear_residual(&x, &w, Some(&b), &wrong).is_err());
    }

    /// Where a gradient is tracked the composed ops run, so training keeps its gradients.
    #[test]
    fn tracked_inputs_take_the_composed_ops_and_keep_their_gradients() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (6, 7), &dev).unwrap()).unwrap();
        let w = Tensor::randn(0f32, 1.0, (4, 7), &dev).unwrap();
        let r = Tensor::randn(0f32, 1.0, (6, 4), &dev).unwrap();
        for y in [
            linear_gelu(x.as_tensor(), &w, None).unwrap(),
            linear_residual(x.as_tensor(), &w, None, &r).unwrap(),
        ] {
            let g = y.sum_all().unwrap().backward().unwrap();
            assert!(g.get(x.as_tensor()).is_some());
        }
    }
}
