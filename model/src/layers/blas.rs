//! Linear layers through the system's OpenBLAS `sgemm` where no gradient is needed.
//!
//! candle's CPU matmul (the `gemm` crate) reaches 50–95 GFLOP/s on this project's 2-core
//! machine where OpenBLAS reaches 180–290 on DaViT's large shapes (the profile of issue 11 has
//! the linears at over half of Florence-2's time). Tensors that carry gradients, other dtypes
//! and other devices keep candle's differentiable path.

use std::os::raw::c_int;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

use super::fast_path::{contiguous_f32, untracked_f32_cpu};

const ROW_MAJOR: c_int = 101;
const NO_TRANS: c_int = 111;
const TRANS: c_int = 112;

#[link(name = "openblas")]
unsafe extern "C" {
    fn cblas_sgemm(
        layout: c_int,
        trans_a: c_int,
        trans_b: c_int,
        m: c_int,
        n: c_int,
        k: c_int,
        alpha: f32,
        a: *const f32,
        lda: c_int,
        b: *const f32,
        ldb: c_int,
        beta: f32,
        c: *mut f32,
        ldc: c_int,
    );
}

/// `out (m×n) = beta·out + x (m×k) · w`, where `w` is `n×k` and used transposed when
/// `w_transposed`, else `k×n`; all row-major and contiguous.
fn sgemm(
    x: &[f32],
    w: &[f32],
    out: &mut [f32],
    (m, k, n): (usize, usize, usize),
    w_transposed: bool,
    beta: f32,
) -> Result<()> {
    if x.len() != m * k || w.len() != n * k || out.len() != m * n {
        candle_core::bail!("blas: buffers do not match ({m}×{k}) · ({k}×{n})")
    }
    let dim = |v: usize| {
        c_int::try_from(v)
            .map_err(|_| candle_core::Error::Msg(format!("blas: dimension {v} too large")))
    };
    let (mi, ki, ni) = (dim(m)?, dim(k)?, dim(n)?);
    // SAFETY: the three slices hold exactly m·k, n·k and m·n f32s (checked above), which is
    // what sgemm reads and writes for these dimensions and leading dimensions; `out` is a
    // unique borrow, so nothing else reads it while sgemm writes.
    unsafe {
        cblas_sgemm(
            ROW_MAJOR,
            NO_TRANS,
            if w_transposed { TRANS } else { NO_TRANS },
            mi,
            ni,
            ki,
            1.0,
            x.as_ptr(),
            ki,
            w.as_ptr(),
            if w_transposed { ki } else { ni },
            beta,
            out.as_mut_ptr(),
            ni,
        )
    }
    Ok(())
}

/// The contiguous f32 data of a CPU storage and its 2-D shape.
fn matrix<'a>(s: &'a CpuStorage, l: &Layout) -> Result<(&'a [f32], usize, usize)> {
    let (r, c) = l.shape().dims2()?;
    Ok((contiguous_f32(s, l, "blas linear: operand")?, r, c))
}

/// `x · wᵀ (+ b)`.
struct BlasLinear;

impl BlasLinear {
    fn run(
        x: (&CpuStorage, &Layout),
        w: (&CpuStorage, &Layout),
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, m, k) = matrix(x.0, x.1)?;
        let (w, n, kw) = matrix(w.0, w.1)?;
        if k != kw {
            candle_core::bail!("blas linear: x is {m}×{k}, w is {n}×{kw}")
        }
        let mut out = vec![0f32; m * n];
        let beta = match bias {
            Some((s, l)) => {
                let b = contiguous_f32(s, l, "blas linear: bias")?;
                if b.len() != n {
                    candle_core::bail!("blas linear: {} biases for {n} outputs", b.len())
                }
                for row in out.chunks_exact_mut(n) {
                    row.copy_from_slice(b);
                }
                1.0
            }
            None => 0.0,
        };
        sgemm(x, w, &mut out, (m, k, n), true, beta)?;
        Ok((CpuStorage::F32(out), Shape::from((m, n))))
    }
}

impl CustomOp2 for BlasLinear {
    fn name(&self) -> &'static str {
        "blas-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        Self::run((s1, l1), (s2, l2), None)
    }
}

impl CustomOp3 for BlasLinear {
    fn name(&self) -> &'static str {
        "blas-linear-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        Self::run((s1, l1), (s2, l2), Some((s3, l3)))
    }
}

/// Batched `a · b` (or `a · bᵀ`) over the leading axes of contiguous tensors.
struct BlasBatchedMatmul {
    b_transposed: bool,
}

impl CustomOp2 for BlasBatchedMatmul {
    fn name(&self) -> &'static str {
        "blas-batched-matmul"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (da, db) = (l1.shape().dims(), l2.shape().dims());
        let r = da.len();
        if r < 2 || db.len() != r || da[..r - 2] != db[..r - 2] {
            candle_core::bail!("blas matmul: shapes {da:?} and {db:?}")
        }
        let (m, k) = (da[r - 2], da[r - 1]);
        let (n, kb) = match self.b_transposed {
            true => (db[r - 2], db[r - 1]),
            false => (db[r - 1], db[r - 2]),
        };
        if k != kb {
            candle_core::bail!(
                "blas matmul: shapes {da:?} and {db:?} (transposed: {})",
                self.b_transposed
            )
        }
        let (Some((a0, a1)), Some((b0, b1))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
        else {
            candle_core::bail!("blas matmul: operands are not contiguous")
        };
        let (a, b) = (
            &s1.as_slice::<f32>()?[a0..a1],
            &s2.as_slice::<f32>()?[b0..b1],
        );
        let batch: usize = da[..r - 2].iter().product();
        let mut out = vec![0f32; batch * m * n];
        for ((o, a), b) in out
            .chunks_exact_mut(m * n)
            .zip(a.chunks_exact(m * k))
            .zip(b.chunks_exact(k * n))
        {
            sgemm(a, b, o, (m, k, n), self.b_transposed, 0.0)?;
        }
        let mut dims = da.to_vec();
        dims[r - 1] = n;
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }
}

/// `a · b`, or `a · bᵀ` with `b_transposed`, batched over the leading axes: OpenBLAS when
/// nothing needs a gradient, candle's matmul otherwise.
pub fn matmul(a: &Tensor, b: &Tensor, b_transposed: bool) -> Result<Tensor> {
    if !untracked_f32_cpu(&[a, b]) {
        return match b_transposed {
            true => a.matmul(&b.t()?),
            false => a.matmul(b),
        };
    }
    a.contiguous()?
        .apply_op2_no_bwd(&b.contiguous()?, &BlasBatchedMatmul { b_transposed })
}

/// `x (rows×in) · wᵀ (+ b)` for a linear layer: OpenBLAS when nothing needs a gradient and all
/// is f32 on the CPU, candle's differentiable matmul otherwise.
pub fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let fast = untracked_f32_cpu(&[x, w]) && b.is_none_or(|b| untracked_f32_cpu(&[b]));
    if !fast {
        let y = x.matmul(&w.t()?)?;
        return match b {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        };
    }
    let (x, w) = (x.contiguous()?, w.contiguous()?);
    match b {
        Some(b) => x.apply_op3_no_bwd(&w, &b.contiguous()?, &BlasLinear),
        None => x.apply_op2_no_bwd(&w, &BlasLinear),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn blas_equals_candle_matmul_with_and_without_bias() -> Result<()> {
        let dev = Device::Cpu;
        for (m, k, n) in [(1, 1, 1), (7, 5, 3), (130, 64, 96)] {
            let x = Tensor::randn(0f32, 1.0, (m, k), &dev)?;
            let w = Tensor::randn(0f32, 1.0, (n, k), &dev)?;
            let b = Tensor::randn(0f32, 1.0, n, &dev)?;
            let reference = x.matmul(&w.t()?)?;
            for (ours, want) in [
                (linear(&x, &w, None)?, reference.clone()),
                (linear(&x, &w, Some(&b))?, reference.broadcast_add(&b)?),
            ] {
                let diff = (ours - want)?.abs()?.max_all()?.to_scalar::<f32>()?;
                assert!(diff < 1e-4, "{m}×{k}×{n}: {diff}");
            }
        }
        Ok(())
    }

    #[test]
    fn batched_blas_equals_candle_matmul() -> Result<()> {
        let dev = Device::Cpu;
        let a = Tensor::randn(0f32, 1.0, (2, 3, 5, 4), &dev)?;
        let b = Tensor::randn(0f32, 1.0, (2, 3, 4, 6), &dev)?;
        let bt = Tensor::randn(0f32, 1.0, (2, 3, 6, 4), &dev)?;
        for (ours, want) in [
            (matmul(&a, &b, false)?, a.matmul(&b)?),
            (matmul(&a, &bt, true)?, a.matmul(&bt.t()?)?),
        ] {
            assert_eq!(ours.dims(), want.dims());
            let diff = (ours - want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(diff < 1e-4, "{diff}");
        }
        Ok(())
    }

    #[test]
    fn tracked_inputs_keep_their_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 4), &dev)?)?;
        let x = Tensor::randn(0f32, 1.0, (2, 4), &dev)?;
        let grads = linear(&x, w.as_tensor(), None)?.sum_all()?.backward()?;
        assert!(grads.get(w.as_tensor()).is_some());
        Ok(())
    }
}
