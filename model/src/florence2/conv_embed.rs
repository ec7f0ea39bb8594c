//! DaViT's strided patch convolutions on channel-last tokens.
//!
//! One im2col straight from the channel-last input (each row one output pixel's `k×k×C_in`
//! patch) and one OpenBLAS matmul give channel-last output with no layout copies. Both carry
//! gradients (col2im adds each patch gradient back onto the input): candle's own conv2d
//! backward runs a naive transposed convolution. Other devices and dtypes keep candle's conv2d
//! between two permutes.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::layers::blas;
use crate::layers::fast_path::{contiguous_f32, f32_cpu, untracked_f32_cpu};

/// `(B, H, W, C_in)` → `(B, H', W', C_out)` with PyTorch `(C_out, C_in, k, k)` weights.
pub fn conv2d_channel_last(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
) -> Result<Tensor> {
    if !f32_cpu(&[x, weight, bias]) {
        return x
            .permute((0, 3, 1, 2))?
            .contiguous()?
            .conv2d(weight, padding, stride, 1, 1)?
            .broadcast_add(&bias.reshape((1, (), 1, 1))?)?
            .permute((0, 2, 3, 1))?
            .contiguous();
    }
    let (b, h, w, _) = x.dims4()?;
    let (c_out, _, k, _) = weight.dims4()?;
    let im2col = Im2ColChannelLast {
        kernel: k,
        stride,
        padding,
    };
    let x = x.contiguous()?;
    let cols = match untracked_f32_cpu(&[&x]) {
        true => x.apply_op1_no_bwd(&im2col)?,
        false => x.apply_op1(im2col)?,
    };
    // (C_out, k, k, C_in) rows match the patch layout of the columns.
    let w2 = weight
        .permute((0, 2, 3, 1))?
        .contiguous()?
        .reshape((c_out, ()))?;
    let oh = (h + 2 * padding - k) / stride + 1;
    let ow = (w + 2 * padding - k) / stride + 1;
    blas::linear(&cols, &w2, Some(bias))?.reshape((b, oh, ow, c_out))
}

/// The taps of output pixel `(oy, ox)` that read inside an `h×w` image, as `(tap, iy, ix)`
/// with `tap = ky·k + kx`: the geometry both im2col and its adjoint walk.
fn patch_taps(
    (oy, ox): (usize, usize),
    (k, s, p): (usize, usize, usize),
    (h, w): (usize, usize),
) -> impl Iterator<Item = (usize, usize, usize)> {
    let inside =
        move |o: usize, kk: usize, n: usize| (o * s + kk).checked_sub(p).filter(|&v| v < n);
    (0..k)
        .filter_map(move |ky| inside(oy, ky, h).map(|iy| (ky, iy)))
        .flat_map(move |(ky, iy)| {
            (0..k).filter_map(move |kx| inside(ox, kx, w).map(|ix| (ky * k + kx, iy, ix)))
        })
}

/// Patches of a channel-last image: `(B, H, W, C)` → `(B·H'·W', k·k·C)`, zeros outside.
struct Im2ColChannelLast {
    kernel: usize,
    stride: usize,
    padding: usize,
}

impl CustomOp1 for Im2ColChannelLast {
    fn name(&self) -> &'static str {
        "im2col-channel-last"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, h, w, c) = layout.shape().dims4()?;
        let x = contiguous_f32(storage, layout, "im2col: input")?;
        let (k, s, p) = (self.kernel, self.stride, self.padding);
        if h + 2 * p < k || w + 2 * p < k || s == 0 {
            candle_core::bail!("im2col: a {k}×{k} kernel does not fit {h}×{w} padded by {p}")
        }
        let oh = (h + 2 * p - k) / s + 1;
        let ow = (w + 2 * p - k) / s + 1;
        let row = k * k * c;
        let mut out = vec![0f32; b * oh * ow * row];
        out.par_chunks_mut(row).enumerate().for_each(|(i, patch)| {
            let (bi, oy, ox) = (i / (oh * ow), (i / ow) % oh, i % ow);
            for (tap, iy, ix) in patch_taps((oy, ox), (k, s, p), (h, w)) {
                let from = ((bi * h + iy) * w + ix) * c;
                patch[tap * c..(tap + 1) * c].copy_from_slice(&x[from..from + c]);
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b * oh * ow, row))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        let col2im = Col2ImChannelLast {
            kernel: self.kernel,
            stride: self.stride,
            padding: self.padding,
            input: x.dims4()?,
        };
        Ok(Some(g.contiguous()?.apply_op1_no_bwd(&col2im)?))
    }
}

/// The adjoint of [`Im2ColChannelLast`]: patch gradients `(B·H'·W', k·k·C)` summed back onto
/// the `(B, H, W, C)` input they were read from.
struct Col2ImChannelLast {
    kernel: usize,
    stride: usize,
    padding: usize,
    input: (usize, usize, usize, usize),
}

impl CustomOp1 for Col2ImChannelLast {
    fn name(&self) -> &'static str {
        "col2im-channel-last"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, h, w, c) = self.input;
        let (k, s, p) = (self.kernel, self.stride, self.padding);
        let oh = (h + 2 * p - k) / s + 1;
        let ow = (w + 2 * p - k) / s + 1;
        let row = k * k * c;
        let g = contiguous_f32(storage, layout, "col2im: gradient")?;
        if g.len() != b * oh * ow * row {
            candle_core::bail!(
                "col2im: {} values for {b}×{oh}×{ow} patches of {row}",
                g.len()
            )
        }
        let mut out = vec![0f32; b * h * w * c];
        // One image per task: patches of different images never overlap.
        out.par_chunks_mut(h * w * c)
            .zip(g.par_chunks(oh * ow * row))
            .for_each(|(img, patches)| {
                for (i, patch) in patches.chunks_exact(row).enumerate() {
                    for (tap, iy, ix) in patch_taps((i / ow, i % ow), (k, s, p), (h, w)) {
                        let to = (iy * w + ix) * c;
                        let from = &patch[tap * c..(tap + 1) * c];
                        for (o, v) in img[to..to + c].iter_mut().zip(from) {
                            *o += v;
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), Shape::from(self.input)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn im2col_path_equals_candle_conv2d() -> Result<()> {
        let dev = Device::Cpu;
        for (h, w, c_in, c_out, k, s, p) in [(13, 11, 3, 8, 7, 4, 3), (9, 10, 6, 5, 3, 2, 1)] {
            let x = Tensor::randn(0f32, 1.0, (2, h, w, c_in), &dev)?;
            let weight = Tensor::randn(0f32, 1.0, (c_out, c_in, k, k), &dev)?;
            let bias = Tensor::randn(0f32, 1.0, c_out, &dev)?;
            let ours = conv2d_channel_last(&x, &weight, &bias, s, p)?;
            let want = x
                .permute((0, 3, 1, 2))?
                .contiguous()?
                .conv2d(&weight, p, s, 1, 1)?
                .broadcast_add(&bias.reshape((1, (), 1, 1))?)?
                .permute((0, 2, 3, 1))?;
            assert_eq!(ours.dims(), want.dims());
            let diff = (ours - want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(diff < 1e-4, "{h}×{w} k={k}: {diff}");
        }
        Ok(())
    }

    /// Gradients of input, weight and bias equal candle's conv2d gradients (on square inputs:
    /// candle 0.11's conv2d backward takes the output padding of both axes from the height).
    #[test]
    fn gradients_equal_candle_conv2d() -> Result<()> {
        let dev = Device::Cpu;
        for (h, w, c_in, c_out, k, s, p) in [(13, 13, 3, 8, 7, 4, 3), (10, 10, 6, 5, 3, 2, 1)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, h, w, c_in), &dev)?)?;
            let weight = Var::from_tensor(&Tensor::randn(0f32, 1.0, (c_out, c_in, k, k), &dev)?)?;
            let bias = Var::from_tensor(&Tensor::randn(0f32, 1.0, c_out, &dev)?)?;
            let ours =
                conv2d_channel_last(x.as_tensor(), weight.as_tensor(), bias.as_tensor(), s, p)?;
            let want = x
                .permute((0, 3, 1, 2))?
                .contiguous()?
                .conv2d(weight.as_tensor(), p, s, 1, 1)?
                .broadcast_add(&bias.reshape((1, (), 1, 1))?)?
                .permute((0, 2, 3, 1))?;
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &dev)?;
            let go = (ours * &probe)?.sum_all()?.backward()?;
            let gw = (want * &probe)?.sum_all()?.backward()?;
            for t in [x.as_tensor(), weight.as_tensor(), bias.as_tensor()] {
                let (Some(a), Some(b)) = (go.get(t), gw.get(t)) else {
                    panic!("a gradient is missing")
                };
                let diff = (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-3, "{h}×{w} k={k}: {diff}");
            }
        }
        Ok(())
    }

    #[test]
    fn tracked_weights_keep_their_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let weight = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 3, 3, 3), &dev)?)?;
        let bias = Tensor::zeros(4, DType::F32, &dev)?;
        let x = Tensor::randn(0f32, 1.0, (1, 6, 6, 3), &dev)?;
        let y = conv2d_channel_last(&x, weight.as_tensor(), &bias, 2, 1)?;
        let grads = y.sqr()?.sum_all()?.backward()?;
        assert!(grads.get(weight.as_tensor()).is_some());
        Ok(())
    }
}
