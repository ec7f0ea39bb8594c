//! Linear layers and attention products through the system's OpenBLAS `sgemm` on the CPU.
//!
//! candle's CPU matmul (the `gemm` crate) reaches 50–95 GFLOP/s on this project's 2-core
//! machine where OpenBLAS reaches 180–290 on DaViT's large shapes (the profile of issue 11 has
//! the linears at over half of Florence-2's time). A linear layer is one GEMM forward and two
//! backward (`∂x = g·W`, `∂W = gᵀ·x`, `∂b = Σ_rows g`): candle's own `Linear` broadcasts its
//! weight over the batch axes and sums the broadcast gradient back element by element, which
//! took over a quarter of a training step. Other dtypes and devices keep candle's path.

use std::os::raw::c_int;

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

use super::fast_path::{contiguous_f32, f32_cpu, untracked_f32_cpu};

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
    fn openblas_set_num_threads(n: c_int);
}

/// Sets how many threads OpenBLAS may use for one product. Training runs its samples on
/// several workers, each issuing small products, where OpenBLAS's own threads only wait and
/// yield: there one thread per product is faster (10.6 against 8.1 samples/s for the `sim`
/// preset without motion).
pub fn set_threads(n: usize) {
    let n = c_int::try_from(n.max(1)).unwrap_or(c_int::MAX);
    // SAFETY: a plain setter of OpenBLAS's thread count, safe to call at any time between
    // products; it takes no pointers.
    unsafe { openblas_set_num_threads(n) }
}

/// `out (m×n) = beta·out + x (m×k) · w`, where `w` is `n×k` and used transposed when
/// `w_transposed`, else `k×n`; all row-major and contiguous.
pub(crate) fn sgemm(
    x: &[f32],
    w: &[f32],
    out: &mut [f32],
    (m, k, n): (usize, usize, usize),
    w_transposed: bool,
    beta: f32,
) -> Result<()> {
    sgemm_t(x, false, w, w_transposed, out, (m, k, n), beta)
}

/// `out (m×n) = beta·out + op(a) · op(b)` with `op(a)` `m×k` (`a` stored `k×m` when
/// `a_transposed`) and `op(b)` `k×n` (`b` stored `n×k` when `b_transposed`); row-major.
fn sgemm_t(
    a: &[f32],
    a_transposed: bool,
    b: &[f32],
    b_transposed: bool,
    out: &mut [f32],
    (m, k, n): (usize, usize, usize),
    beta: f32,
) -> Result<()> {
    let (x, w, w_transposed) = (a, b, b_transposed);
    if x.len() != m * k || w.len() != n * k || out.len() != m * n {
        candle_core::bail!("blas: buffers do not match ({m}×{k}) · ({k}×{n})")
    }
    let dim = |v: usize| {
        c_int::try_from(v)
            .map_err(|_| candle_core::Error::Msg(format!("blas: dimension {v} too large")))
    };
    let (mi, ki, ni) = (dim(m)?, dim(k)?, dim(n)?);
    // SAFETY: the three slices hold exactly m·k, n·k and m·n f32s (checked above), which is
    // what sgemm reads and writes for these dimensions, transpositions and leading dimensions
    // (k or m for `a`, k or n for `b`, n for `out`); `out` is a unique borrow, so nothing else
    // reads it while sgemm writes.
    unsafe {
        cblas_sgemm(
            ROW_MAJOR,
            if a_transposed { TRANS } else { NO_TRANS },
            if w_transposed { TRANS } else { NO_TRANS },
            mi,
            ni,
            ki,
            1.0,
            x.as_ptr(),
            if a_transposed { mi } else { ki },
            w.as_ptr(),
            if w_transposed { ki } else { ni },
            beta,
            out.as_mut_ptr(),
            ni,
        )
    }
    Ok(())
}

/// A row-major matrix inside a slice: `rows × cols` from `offset`, rows `ld` apart.
#[derive(Clone, Copy, Debug)]
pub struct Strided {
    pub offset: usize,
    pub rows: usize,
    pub cols: usize,
    pub ld: usize,
}

impl Strided {
    /// Whether every element lies inside a slice of `len` (and `ld` covers a row).
    fn fits(&self, len: usize) -> bool {
        self.ld >= self.cols.max(1)
            && (self.rows == 0
                || self.cols == 0
                || self
                    .offset
                    .checked_add((self.rows - 1) * self.ld + self.cols)
                    .is_some_and(|end| end <= len))
    }
}

/// `out = alpha · op(a) · op(b) + beta · out` on matrices inside slices ([`Strided`]; `op` the
/// transpose where asked, so `a` is stored `m×k` or `k×m`, `b` `k×n` or `n×k`, `out` `m×n`).
/// Lets a kernel multiply sub-blocks of a larger tensor (one head's or group's channels)
/// without copying them out.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_strided(
    a: &[f32],
    am: Strided,
    a_transposed: bool,
    b: &[f32],
    bm: Strided,
    b_transposed: bool,
    out: &mut [f32],
    om: Strided,
    alpha: f32,
    beta: f32,
) -> Result<()> {
    let (m, k) = if a_transposed {
        (am.cols, am.rows)
    } else {
        (am.rows, am.cols)
    };
    let (kb, n) = if b_transposed {
        (bm.cols, bm.rows)
    } else {
        (bm.rows, bm.cols)
    };
    if k != kb || om.rows != m || om.cols != n {
        candle_core::bail!("blas: ({m}×{k}) · ({kb}×{n}) into {}×{}", om.rows, om.cols)
    }
    if !(am.fits(a.len()) && bm.fits(b.len()) && om.fits(out.len())) {
        candle_core::bail!("blas: a strided operand runs past its buffer")
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    let dim = |v: usize| {
        c_int::try_from(v)
            .map_err(|_| candle_core::Error::Msg(format!("blas: dimension {v} too large")))
    };
    // SAFETY: each operand's elements (offset + r·ld + c for r < rows, c < cols) lie inside
    // its slice (`fits`, checked above), and sgemm reads exactly those of `a` and `b` and
    // writes exactly those of `out` for these dimensions, transpositions and leading
    // dimensions; `out` is a unique borrow, so nothing else touches it while sgemm writes.
    // With k = 0 sgemm only scales `out` by beta.
    unsafe {
        cblas_sgemm(
            ROW_MAJOR,
            if a_transposed { TRANS } else { NO_TRANS },
            if b_transposed { TRANS } else { NO_TRANS },
            dim(m)?,
            dim(n)?,
            dim(k)?,
            alpha,
            a.as_ptr().add(am.offset),
            dim(am.ld)?,
            b.as_ptr().add(bm.offset),
            dim(bm.ld)?,
            beta,
            out.as_mut_ptr().add(om.offset),
            dim(om.ld)?,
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
        let b = bias
            .map(|(s, l)| contiguous_f32(s, l, "blas linear: bias"))
            .transpose()?;
        let out = linear_rows(x, w, b, (m, k, n))?;
        Ok((CpuStorage::F32(out), Shape::from((m, n))))
    }
}

/// `x (m×k) · wᵀ (+ b)` for `w (n×k)`, row-major: the bias rows are written once, without
/// zeroing first, and the product adds to them.
pub(crate) fn linear_rows(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    (m, k, n): (usize, usize, usize),
) -> Result<Vec<f32>> {
    let (mut out, beta) = match bias {
        Some(b) if b.len() != n => {
            candle_core::bail!("blas linear: {} biases for {n} outputs", b.len())
        }
        Some(b) => (b.repeat(m), 1.0),
        None => (vec![0f32; m * n], 0.0),
    };
    sgemm(x, w, &mut out, (m, k, n), true, beta)?;
    Ok(out)
}

/// The gradients of `y = x·wᵀ (+ b)` for `g = ∂L/∂y`; `None` for operands that track nothing.
fn linear_grads(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    g: &Tensor,
) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
    let g = g.contiguous()?;
    let gx = match x.track_op() {
        true => Some(g.apply_op2_no_bwd(&w.contiguous()?, &Gemm::new(false, false))?),
        false => None,
    };
    let gw = match w.track_op() {
        true => Some(g.apply_op2_no_bwd(&x.contiguous()?, &Gemm::new(true, false))?),
        false => None,
    };
    let gb = match b {
        Some(b) if b.track_op() => Some(column_sums(&g)?),
        _ => None,
    };
    Ok((gx, gw, gb))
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

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, _) = linear_grads(x, w, None, g)?;
        Ok((gx, gw))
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

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        linear_grads(x, w, Some(b), g)
    }
}

/// `op(a) · op(b)` of two contiguous matrices (no gradient: it runs inside backward passes).
struct Gemm {
    a_transposed: bool,
    b_transposed: bool,
}

impl Gemm {
    fn new(a_transposed: bool, b_transposed: bool) -> Self {
        Self {
            a_transposed,
            b_transposed,
        }
    }
}

impl CustomOp2 for Gemm {
    fn name(&self) -> &'static str {
        "blas-gemm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (a, ar, ac) = matrix(s1, l1)?;
        let (b, br, bc) = matrix(s2, l2)?;
        let (m, k) = if self.a_transposed {
            (ac, ar)
        } else {
            (ar, ac)
        };
        let (kb, n) = if self.b_transposed {
            (bc, br)
        } else {
            (br, bc)
        };
        if k != kb {
            candle_core::bail!(
                "blas gemm: {ar}×{ac} (transposed: {}) · {br}×{bc} (transposed: {})",
                self.a_transposed,
                self.b_transposed
            )
        }
        let mut out = vec![0f32; m * n];
        sgemm_t(
            a,
            self.a_transposed,
            b,
            self.b_transposed,
            &mut out,
            (m, k, n),
            0.0,
        )?;
        Ok((CpuStorage::F32(out), Shape::from((m, n))))
    }
}

/// The sums of a matrix's columns, `(rows, n) → (n)`, without gradient: a bias gradient.
/// candle's `sum(0)` walks such a reduction element by element with index arithmetic.
pub fn column_sums(g: &Tensor) -> Result<Tensor> {
    g.contiguous()?.apply_op1_no_bwd(&ColumnSums)
}

struct ColumnSums;

impl CustomOp1 for ColumnSums {
    fn name(&self) -> &'static str {
        "column-sums"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (g, _, n) = matrix(s, l)?;
        let mut out = vec![0f32; n];
        for row in g.chunks_exact(n.max(1)) {
            for (o, v) in out.iter_mut().zip(row) {
                *o += v;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(n)))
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

/// `x (rows×in) · wᵀ (+ b)` for a linear layer: OpenBLAS when all is f32 on the CPU (with
/// its gradients when any operand tracks one), candle's differentiable matmul otherwise.
pub fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    if !(f32_cpu(&[x, w]) && b.is_none_or(|b| f32_cpu(&[b]))) {
        let y = x.matmul(&w.t()?)?;
        return match b {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        };
    }
    let tracked = x.track_op() || w.track_op() || b.is_some_and(Tensor::track_op);
    let (x, w) = (x.contiguous()?, w.contiguous()?);
    match (b, tracked) {
        (Some(b), false) => x.apply_op3_no_bwd(&w, &b.contiguous()?, &BlasLinear),
        (None, false) => x.apply_op2_no_bwd(&w, &BlasLinear),
        (Some(b), true) => x.apply_op3(&w, &b.contiguous()?, BlasLinear),
        (None, true) => x.apply_op2(&w, BlasLinear),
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

    /// A product of sub-blocks read in place equals the product of the copied-out blocks,
    /// transposed or not; an operand that runs past its buffer is refused before sgemm runs.
    #[test]
    fn strided_products_read_sub_blocks_in_place_and_refuse_overruns() -> Result<()> {
        // A 5×9 buffer; a = rows 1..5, cols 2..5 (4×3), b = rows 0..3, cols 6..8 (3×2) stored
        // at ld 9.
        let buf: Vec<f32> = (0..45).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
        let at = |r: usize, c: usize| buf[r * 9 + c];
        let a = Strided {
            offset: 9 + 2,
            rows: 4,
            cols: 3,
            ld: 9,
        };
        let b = Strided {
            offset: 6,
            rows: 3,
            cols: 2,
            ld: 9,
        };
        let mut out = vec![1f32; 4 * 2];
        let om = Strided {
            offset: 0,
            rows: 4,
            cols: 2,
            ld: 2,
        };
        sgemm_strided(&buf, a, false, &buf, b, false, &mut out, om, 2.0, 0.5)?;
        for i in 0..4 {
            for j in 0..2 {
                let dot: f32 = (0..3).map(|k| at(1 + i, 2 + k) * at(k, 6 + j)).sum();
                assert_eq!(out[i * 2 + j], 2.0 * dot + 0.5);
            }
        }
        // aᵀ (3×4) · a (4×3).
        let mut gram = vec![0f32; 9];
        let gm = Strided {
            offset: 0,
            rows: 3,
            cols: 3,
            ld: 3,
        };
        sgemm_strided(&buf, a, true, &buf, a, false, &mut gram, gm, 1.0, 0.0)?;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..4).map(|k| at(1 + k, 2 + i) * at(1 + k, 2 + j)).sum();
                assert_eq!(gram[i * 3 + j], dot);
            }
        }
        let past = Strided {
            offset: 9 + 2,
            rows: 5,
            cols: 3,
            ld: 9,
        };
        let mut five = vec![0f32; 10];
        let fm = Strided {
            offset: 0,
            rows: 5,
            cols: 2,
            ld: 2,
        };
        assert!(sgemm_strided(&buf, past, false, &buf, b, false, &mut five, fm, 1.0, 0.0).is_err());
        Ok(())
    }
}
