//! DaViT's depthwise `k×k` convolution (its conditional position encoding) on channel-last
//! tokens, zero padding `k/2`.
//!
//! One direct kernel (bias, then the taps in row-major order) reads every input once per tap
//! and writes every output once, with its own backward pass: the input gradient is the same
//! kernel over the output gradient with the taps flipped, the tap and bias gradients are sums
//! per channel. A sum of shifted, per-channel-scaled copies that candle differentiates itself
//! remains for other devices and dtypes (candle's grouped conv2d would run one conv per channel;
//! its backward sums every broadcast tap back element by element).

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use crate::layers::fast_path::{contiguous_f32, f32_cpu, untracked_f32_cpu};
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
            if f32_cpu(&[x, &self.weight, &self.bias]) {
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

    /// The composed path: a sum of shifted, per-channel-scaled copies.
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

    /// `x + conv(x)` (DaViT's residual around its position encoding): one pass of the direct
    /// kernel, its accumulator starting at the input, where nothing needs a gradient (f32 on
    /// the CPU); the convolution and an add otherwise.
    pub fn forward_residual(&self, x: &Tensor) -> Result<Tensor> {
        if !untracked_f32_cpu(&[x, &self.weight, &self.bias]) {
            let y = self.forward(x)?;
            return time("residual adds", || x + y);
        }
        time("depthwise conv + residual", || self.direct(x, true))
    }

    /// The direct kernel, with its backward pass where anything tracks a gradient.
    pub fn forward_direct(&self, x: &Tensor) -> Result<Tensor> {
        self.direct(x, false)
    }

    fn direct(&self, x: &Tensor, residual: bool) -> Result<Tensor> {
        let c = x.dim(3)?;
        let taps = self.taps(c)?;
        let (x, bias) = (x.contiguous()?, self.bias.contiguous()?);
        let kernel = DirectKernel {
            kernel: self.kernel,
            flipped: false,
            residual,
        };
        match untracked_f32_cpu(&[&x, &taps, &bias]) {
            true => x.apply_op3_no_bwd(&taps, &bias, &kernel),
            false => x.apply_op3(&taps, &bias, kernel),
        }
    }
}

/// The direct depthwise kernel: arguments `(B, H, W, C)` tokens, `(k·k, C)` taps, `(C)` bias.
/// `flipped` reads tap `k·k - 1 - t` for tap `t` (the kernel rotated by 180°: the input
/// gradient of the unflipped kernel, for odd `k`). `residual` adds the input itself: the
/// output is `x + conv(x)`.
struct DirectKernel {
    kernel: usize,
    flipped: bool,
    residual: bool,
}

/// `∂L/∂taps (k·k, C)` of the depthwise kernel from the output gradient and the input, both
/// `(B, H, W, C)`.
struct TapGradients {
    kernel: usize,
}

impl candle_core::CustomOp2 for TapGradients {
    fn name(&self) -> &'static str {
        "depthwise-conv-tap-gradients"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, h, w, c) = xl.shape().dims4()?;
        if gl.shape() != xl.shape() {
            candle_core::bail!(
                "depthwise conv backward: gradient {:?}, input {:?}",
                gl.shape(),
                xl.shape()
            )
        }
        let (g, x) = (
            contiguous_f32(gs, gl, "depthwise conv backward: gradient")?,
            contiguous_f32(xs, xl, "depthwise conv backward: input")?,
        );
        let k = self.kernel;
        let pad = k / 2;
        let mut out = vec![0f32; k * k * c];
        // One tap per task: Σ over images and output pixels of g · the input under the tap.
        out.par_chunks_mut(c).enumerate().for_each(|(t, acc)| {
            let (dy, dx) = (t / k, t % k);
            for bi in 0..b {
                for y in 0..h {
                    let Some(yy) = (y + dy).checked_sub(pad).filter(|&v| v < h) else {
                        continue;
                    };
                    for xo in 0..w {
                        let Some(xx) = (xo + dx).checked_sub(pad).filter(|&v| v < w) else {
                            continue;
                        };
                        let go = ((bi * h + y) * w + xo) * c;
                        let xi = ((bi * h + yy) * w + xx) * c;
                        for ((a, gv), xv) in acc.iter_mut().zip(&g[go..go + c]).zip(&x[xi..xi + c])
                        {
                            *a += gv * xv;
                        }
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((k * k, c))))
    }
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
        let (flipped, residual) = (self.flipped, self.residual);
        let mut out = vec![0f32; b * h * w * c];
        // One output row (fixed image and y) per task.
        out.par_chunks_mut(w * c)
            .enumerate()
            .for_each(|(row, orow)| {
                let (bi, y) = (row / h, row % h);
                for (xo, o) in orow.chunks_exact_mut(c).enumerate() {
                    o.copy_from_slice(bias);
                    if residual {
                        let at = ((bi * h + y) * w + xo) * c;
                        for (o, i) in o.iter_mut().zip(&x[at..at + c]) {
                            *o += i;
                        }
                    }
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
                            let t = match flipped {
                                true => k * k - 1 - (dy * k + dx),
                                false => dy * k + dx,
                            };
                            let tap = &taps[t * c..(t + 1) * c];
                            for ((o, t), i) in o.iter_mut().zip(tap).zip(input) {
                                *o += t * i;
                            }
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        taps: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let c = x.dim(3)?;
        if self.residual {
            candle_core::bail!(
                "the residual depthwise kernel runs only where nothing needs a gradient"
            )
        }
        let gx = match x.track_op() {
            true => Some(g.apply_op3_no_bwd(
                &taps.contiguous()?,
                &bias.zeros_like()?,
                &DirectKernel {
                    kernel: self.kernel,
                    flipped: !self.flipped,
                    residual: false,
                },
            )?),
            false => None,
        };
        let gt = match taps.track_op() {
            true => Some(g.apply_op2_no_bwd(
                &x.contiguous()?,
                &TapGradients {
                    kernel: self.kernel,
                },
            )?),
            false => None,
        };
        let gb = match bias.track_op() {
            true => Some(crate::layers::blas::column_sums(&g.reshape(((), c))?)?),
            false => None,
        };
        Ok((gx, gt, gb))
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

    /// The residual kernel equals the convolution plus its input.
    #[test]
    fn the_residual_kernel_adds_the_input() -> Result<()> {
        let dev = Device::Cpu;
        for (b, h, w, c, k) in [(1, 7, 5, 12, 3), (2, 4, 9, 3, 3)] {
            let dw = conv(c, k)?;
            let x = Tensor::randn(0f32, 1.0, (b, h, w, c), &dev)?;
            let fused = dw.forward_residual(&x)?;
            let composed = (&x + dw.forward_shifted(&x)?)?;
            let diff = (fused - composed)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "{b}×{h}×{w}×{c}, k={k}: {diff}");
        }
        Ok(())
    }

    /// The direct kernel's backward pass equals candle's gradients of the shifted copies.
    #[test]
    fn direct_gradients_equal_the_shifted_copies() -> Result<()> {
        let dev = Device::Cpu;
        for (b, h, w, c, k) in [(1, 7, 5, 6, 3), (2, 4, 9, 3, 3), (1, 6, 6, 4, 5)] {
            let dw = conv(c, k)?;
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, h, w, c), &dev)?)?;
            let probe = Tensor::randn(0f32, 1.0, (b, h, w, c), &dev)?;
            let loss = |y: Tensor| (y * &probe)?.sum_all();
            let gd = loss(dw.forward_direct(x.as_tensor())?)?.backward()?;
            let gs = loss(dw.forward_shifted(x.as_tensor())?)?.backward()?;
            for t in [x.as_tensor(), &dw.weight, &dw.bias] {
                let (Some(a), Some(s)) = (gd.get(t), gs.get(t)) else {
                    panic!("a gradient is missing")
                };
                let diff = (a - s)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-4, "{b}×{h}×{w}×{c}, k={k}: {diff}");
            }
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
