//! The exact (erf) GELU, `x·(1 + erf(x/√2))/2`, as an inference kernel.
//!
//! candle's CPU `gelu_erf` evaluates a scalar `erf` per element on one thread. Here `erf` is a
//! rational function of `x²` (odd numerator of degree 13 over an even denominator of degree
//! 8 on `[-4, 4]`, ±1 beyond: the approximation Eigen and XLA use for f32), pure arithmetic
//! the compiler vectorises, split over rayon's threads. Where a gradient is tracked (training)
//! or the tensor is not f32 on the CPU, candle's op runs.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::layers::fast_path::{contiguous_f32, untracked_f32_cpu};

/// Elements per rayon task: large enough that splitting costs nothing next to the work.
const CHUNK: usize = 1 << 14;

/// `erf(x)` in f32, within 5e-7 of the exact value on the whole line (tested; f32's own
/// spacing near 1 is 6e-8).
#[inline(always)]
fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let p = -2.726_142_3e-10_f32;
    let p = p * x2 + 2.770_681_4e-8;
    let p = p * x2 - 2.101_024e-6;
    let p = p * x2 - 5.692_506_4e-5;
    let p = p * x2 - 7.349_906_3e-4;
    let p = p * x2 - 2.954_600_2e-3;
    let p = p * x2 - 1.609_603_3e-2;
    let q = -1.456_607_2e-5_f32;
    let q = q * x2 - 2.133_740_6e-4;
    let q = q * x2 - 1.682_827e-3;
    let q = q * x2 - 7.373_329_2e-3;
    let q = q * x2 - 1.426_474e-2;
    x * p / q
}

#[inline(always)]
fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

struct GeluErf;

impl CustomOp1 for GeluErf {
    fn name(&self) -> &'static str {
        "gelu-erf-rational"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let mut out = contiguous_f32(s, l, "GELU input")?.to_vec();
        gelu_in_place(&mut out);
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }
}

/// `x ← gelu(x)` element-wise, over rayon's threads (the kernel of [`gelu_erf`], for a buffer
/// a fused op owns).
pub(crate) fn gelu_in_place(xs: &mut [f32]) {
    xs.par_chunks_mut(CHUNK).for_each(|xs| {
        for v in xs {
            *v = gelu(*v);
        }
    });
}

/// The exact GELU of `x`: the rational-`erf` kernel where nothing needs a gradient (f32 on the
/// CPU), candle's `gelu_erf` otherwise.
pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    if untracked_f32_cpu(&[x]) {
        x.contiguous()?.apply_op1_no_bwd(&GeluErf)
    } else {
        x.gelu_erf()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::{Device, Var};

    /// A reference `erf` in f64 (Abramowitz–Stegun 7.1.28 is too coarse; this is the series
    /// for |x| < 3 and the continued fraction beyond, both to 1e-12).
    fn erf_f64(x: f64) -> f64 {
        let a = x.abs();
        let v = if a < 3.0 {
            let mut term = a;
            let mut sum = a;
            let mut n = 0.0;
            while term.abs() > 1e-17 {
                n += 1.0;
                term *= -a * a / n;
                sum += term / (2.0 * n + 1.0);
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            // erfc(a) = e^{-a²}/√π · 1/(a + 1/2/(a + 1/(a + 3/2/(a + …))))
            let mut f = a;
            for k in (1..60).rev() {
                f = a + (k as f64 / 2.0) / f;
            }
            1.0 - (-a * a).exp() / (std::f64::consts::PI.sqrt() * f)
        };
        v.copysign(x)
    }

    #[test]
    fn the_rational_erf_is_within_5e_7_everywhere() {
        let mut worst = 0f64;
        for i in -80_000..=80_000 {
            let x = i as f64 * 1e-4;
            worst = worst.max((erf(x as f32) as f64 - erf_f64(x)).abs());
        }
        assert!(worst < 5e-7, "max |erf error| {worst:e}");
        assert!((erf(f32::INFINITY) - 1.0).abs() < 5e-7);
        assert!((erf(f32::NEG_INFINITY) + 1.0).abs() < 5e-7);
        assert!(erf(f32::NAN).is_nan());
    }

    /// The kernel agrees with candle's `gelu_erf` on random inputs of every scale, including a
    /// length no chunk divides; a tracked input takes candle's op and keeps its gradient.
    #[test]
    fn the_kernel_matches_candles_gelu_and_leaves_tracked_inputs_to_it() {
        let dev = Device::Cpu;
        let n = 3 * CHUNK + 17;
        let x = (Tensor::randn(0f32, 1.0, n, &dev).unwrap()
            * Tensor::randn(0f32, 3.0, n, &dev).unwrap())
        .unwrap();
        let want: Vec<f32> = x.gelu_erf().unwrap().to_vec1().unwrap();
        let got: Vec<f32> = gelu_erf(&x).unwrap().to_vec1().unwrap();
        let inputs: Vec<f32> = x.to_vec1().unwrap();
        for ((g, w), x) in got.iter().zip(&want).zip(&inputs) {
            // 5e-7 of erf's error at most, plus a unit or two of f32 rounding at |x|.
            let bound = 5e-7 * x.abs().min(4.0) + 2.5e-7 * x.abs() + 1e-7;
            assert!((g - w).abs() <= bound, "gelu({x}): {g} against {w}");
        }
        let v = Var::from_tensor(&x).unwrap();
        let y = gelu_erf(v.as_tensor()).unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        assert!(g.get(v.as_tensor()).is_some());
    }
}
