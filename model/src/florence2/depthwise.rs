//! DaViT's depthwise `k×k` convolution (its conditional position encoding) on channel-last
//! tokens, zero padding `k/2`.
//!
//! Two paths with the same arithmetic (bias, then the taps in row-major order): when no
//! gradient is needed (inference, or a frozen tower) one direct kernel reads every input once
//! per tap and writes every output once; otherwise a sum of shifted, per-channel-scaled copies
//! that candle can differentiate (candle's grouped conv2d would run one conv per channel).

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use crate::layers::fast_path::{contiguous_f32, untracked_f32_cpu};
use crate::profile::time;

/// A depthwise convolution with PyTorch's `Conv2d(C, C, k, groups=C, padding=k/2)` weights.
#[derive(Clone, Debug)]
pub struct DepthwiseConv {
    /// `(C, 1, k, k)` as in PyTorch's `Conv2d(groups=C)`.
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
}

impl DepthwiseConv {
    /// Reads `weight` and `bias` under `vb` (PyTorch's default uniform init when absent).
    pub fn new(dim: usize, kernel: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / ((kernel * kernel) as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = vb.get_with_hints((dim, 1, kernel, kernel), "weight", init)?;
        let bias = vb.get_with_hints(dim, "bias", init)?;
        Ok(Self {
            weight,
            bias,
            kernel,
        })
    }

    /// `(B, H, W, C)` → `(B, H, W, C)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        time("depthwise conv", || {
            if untracked_f32_cpu(&[x, &self.weight, &self.bias]) {
                self.forward_direct(x)
            } else {
                self.forward_shifted(x)
            }
        })
    }

    /// (k·k, C): one row of channel weights per tap.
    fn taps(&self, c: usize) -> Result<Tensor> {
        let k = self.kernel;
        self.weight.reshape((c, k * k))?.t()?.contiguous()
    }

    /// The differentiable path: a sum of shifted, per-channel-scaled copies.
    pub fn forward_shifted(&self, x: &Tensor) -> Result<Tensor> {
        let (_, h, w, c) = x.dims4()?;
        let k = self.kernel;
        let pad = k / 2;
        let padded = x.pad_with_zeros(1, pad, pad)?.pad_with_zeros(2, pad, pad)?;
        let taps = self.taps(c)?;
        let mut acc = self.bias.broadcast_as(x.shape())?.contiguous()?;
        for dy in 0..k {
            for dx in 0..k {
                let tap = taps.get(dy * k + dx)?;
                let shifted = padded.narrow(1, dy, h)?.narrow(2, dx, w)?;
                acc = (acc + shifted.broadcast_mul(&tap)?)?;
            }
        }
        Ok(acc)
    }

    /// The direct kernel (no gradient).
    pub fn forward_direct(&self, x: &Tensor) -> Result<Tensor> {
        let c = x.dim(3)?;
        let taps = self.taps(c)?;
        x.contiguous()?.apply_op3_no_bwd(
            &taps,
            &self.bias.contiguous()?,
            &DirectKernel {
                kernel: self.kernel,
            },
        )
    }
}

/// The direct depthwise kernel: arguments `(B, H, W, C)` tokens, `(k·k, C)` taps, `(C)` bias.
struct DirectKernel {
    kernel: usize,
}

impl CustomOp3 for DirectKernel {
    fn name(&self) -> &'static str {
        "depthwise-conv-channel-last"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ts: &CpuStorage,
        tl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, h, w, c) = xl.shape().dims4()?;
        let k = self.kernel;
        let (x, taps, bias) = (
            contiguous_f32(xs, xl, "depthwise conv: input")?,
            contiguous_f32(ts, tl, "depthwise conv: taps")?,
            contiguous_f32(bs, bl, "depthwise conv: bias")?,
        );
        if taps.len() != k * k * c || bias.len() != c {
            candle_core::bail!(
                "depthwise conv: {} taps and {} biases for {c} channels and a {k}×{k} kernel",
                taps.len(),
                bias.len()
            )
        }
        let pad = k / 2;
        let mut out = vec![0f32; b * h * w * c];
        // One output row (fixed image and y) per task.
        out.par_chunks_mut(w * c)
            .enumerate()
            .for_each(|(row, orow)| {
                let (bi, y) = (row / h, row % h);
                for (xo, o) in orow.chunks_exact_mut(c).enumerate() {
                    o.copy_from_slice(bias);
                    for dy in 0..k {
                        let Some(yy) = (y + dy).checked_sub(pad).filter(|&v| v < h) else {
                            continue;
                        };
                        for dx in 0..k {
                            let Some(xx) = (xo + dx).checked_sub(pad).filter(|&v| v < w) else {
                                continue;
                            };
                            let at = ((bi * h + yy) * w + xx) * c;
                            let input = &x[at..at + c];
                            let tap = &taps[(dy * k + dx) * c..(dy * k + dx + 1) * c];
                            for ((o, t), i) in o.iter_mut().zip(tap).zip(input) {
                                *o += t * i;
                            }
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn conv(c: usize, k: usize) -> Result<DepthwiseConv> {
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &Device::Cpu);
        DepthwiseConv::new(c, k, vb)
    }

    #[test]
    fn both_paths_match_grouped_conv2d() -> Result<()> {
        let dev = Device::Cpu;
        let dw = conv(5, 3)?;
        let x = Tensor::arange(0f32, 2.0 * 4.0 * 6.0 * 5.0, &dev)?
            .reshape((2, 4, 6, 5))?
            .sin()?;
        let reference = x
            .permute((0, 3, 1, 2))?
            .contiguous()?
            .conv2d(&dw.weight, 1, 1, 1, 5)?
            .broadcast_add(&dw.bias.reshape((1, 5, 1, 1))?)?
            .permute((0, 2, 3, 1))?;
        for ours in [dw.forward_shifted(&x)?, dw.forward_direct(&x)?] {
            let diff = (ours - &reference)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "diff {diff}");
        }
        Ok(())
    }

    #[test]
    fn direct_kernel_equals_the_shifted_copies() -> Result<()> {
        let dev = Device::Cpu;
        for (b, h, w, c, k) in [(1, 7, 5, 12, 3), (2, 4, 9, 3, 3), (1, 6, 6, 8, 5)] {
            let dw = conv(c, k)?;
            let x = Tensor::randn(0f32, 1.0, (b, h, w, c), &dev)?;
            let a = dw.forward_direct(&x)?;
            let s = dw.forward_shifted(&x)?;
            let diff = (a - s)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "{b}×{h}×{w}×{c}, k={k}: {diff}");
        }
        Ok(())
    }

    #[test]
    fn gradients_take_the_differentiable_path() -> Result<()> {
        let dev = Device::Cpu;
        let dw = conv(4, 3)?;
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, 5, 5, 4), &dev)?)?;
        let y = dw.forward(x.as_tensor())?;
        let grads = y.sqr()?.sum_all()?.backward()?;
        assert!(grads.get(x.as_tensor()).is_some());
        assert!(grads.get(&dw.weight).is_some());
        Ok(())
    }
}
