//! Inference linears with the op after them fused in: `gelu(x·wᵀ + b)` (an MLP's first layer)
//! and `r + x·wᵀ + b` (a residual branch's last layer).
//!
//! Composed, each is a GEMM into a fresh buffer, then a second full pass that allocates
//! another buffer for the GELU or the residual add. Fused, the output buffer starts as the
//! bias rows (or the residual plus the bias), the GEMM accumulates into it, and the GELU runs
//! in place: one buffer and one pass fewer. Where anything tracks a gradient, or the tensors
//! are not f32 on the CPU, the composed ops run.

use candle_core::{Result, Storage, Tensor};
use rayon::prelude::*;

use super::blas::sgemm;
use super::fast_path::untracked_f32_cpu;
use super::gelu::{gelu_erf, gelu_in_place};
use super::linear::linear_flat;

/// Output rows per rayon task when the buffer is initialised from the residual.
const ROWS_PER_TASK: usize = 64;

/// Runs `f` on the f32 data of a CPU tensor, read under its storage lock (a non-contiguous
/// tensor is made contiguous first).
fn with_data<T>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<T>) -> Result<T> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("fused linear: a CPU tensor was expected")
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("fused linear: a contiguous tensor was expected")
    };
    f(&cpu.as_slice::<f32>()?[start..end])
}

/// `(rows, in)` of `x` folded over its leading axes, `out` from `w`'s `(out, in)`.
fn shapes(x: &Tensor, w: &Tensor) -> Result<(usize, usize, usize, Vec<usize>)> {
    let (n, k) = w.dims2()?;
    let dims = x.dims();
    let last = *dims.last().unwrap_or(&0);
    if last != k {
        candle_core::bail!("fused linear: input {dims:?} for a ({n}, {k}) weight")
    }
    let mut out_dims = dims.to_vec();
    if let Some(d) = out_dims.last_mut() {
        *d = n;
    }
    Ok((x.elem_count() / k.max(1), k, n, out_dims))
}

/// `x·wᵀ + b` into a buffer initialised by `init` (which writes every element), then `epilogue`
/// on the result.
fn fused(
    x: &Tensor,
    w: &Tensor,
    init: impl FnOnce(usize, usize) -> Result<Vec<f32>>,
    epilogue: impl FnOnce(&mut [f32]),
) -> Result<Tensor> {
    let (m, k, n, out_dims) = shapes(x, w)?;
    let mut out = init(m, n)?;
    with_data(x, |xd| {
        with_data(w, |wd| sgemm(xd, wd, &mut out, (m, k, n), true, 1.0))
    })?;
    epilogue(&mut out);
    Tensor::from_vec(out, out_dims, x.device())
}

/// `m` rows of `bias` (zeros without one).
fn bias_rows(b: Option<&Tensor>, m: usize, n: usize) -> Result<Vec<f32>> {
    match b {
        Some(b) => with_data(b, |bd| {
            if bd.len() != n {
                candle_core::bail!("fused linear: {} biases for {n} outputs", bd.len())
            }
            Ok(bd.repeat(m))
        }),
        None => Ok(vec![0f32; m * n]),
    }
}

/// `gelu(x·wᵀ + b)` over the last axis of `x` (the exact GELU of [`gelu_erf`]).
pub fn linear_gelu(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let mut ts = vec![x, w];
    ts.extend(b);
    if !untracked_f32_cpu(&ts) {
        return gelu_erf(&linear_flat(x, w, b)?);
    }
    crate::profile::time("matmul (linear) + gelu", || {
        fused(x, w, |m, n| bias_rows(b, m, n), gelu_in_place)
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
        return residual + linear_flat(x, w, b)?;
    }
    let (m, _, n, out_dims) = shapes(x, w)?;
    if residual.dims() != out_dims.as_slice() {
        candle_core::bail!(
            "fused linear: residual {:?} for an output {out_dims:?}",
            residual.dims()
        )
    }
    crate::profile::time("matmul (linear) + residual", || {
        let init = |m: usize, n: usize| -> Result<Vec<f32>> {
            let mut out = with_data(residual, |r| Ok(r.to_vec()))?;
            if let Some(b) = b {
                with_data(b, |bd| {
                    out.par_chunks_mut(n * ROWS_PER_TASK).for_each(|rows| {
                        for row in rows.chunks_exact_mut(n) {
                            for (o, v) in row.iter_mut().zip(bd) {
                                *o += v;
                            }
                        }
                    });
                    Ok(())
                })?;
            }
            debug_assert_eq!(out.len(), m * n);
            Ok(out)
        };
        fused(x, w, |_, _| init(m, n), |_| ())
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
