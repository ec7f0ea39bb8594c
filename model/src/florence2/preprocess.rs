//! Image preprocessing as the Florence-2 processor does it: resize to `S×S` with Pillow's
//! bicubic filter (ignoring aspect ratio), scale to [0, 1], normalise with ImageNet mean/std.
//!
//! The resampler reproduces Pillow 13.0.0's 8-bit path (separable, antialiased when shrinking,
//! fixed-point coefficients, a u8 image between the two passes, and Pillow's choice of which pass
//! runs first), and the normalisation repeats the processor's float steps, so the pixels equal the
//! Python processor's bit for bit (tests/florence2_parity.rs).

use candle_core::{Device, Result, Tensor};

/// ImageNet channel means (RGB) used by the Florence-2 processor.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Pillow's `PRECISION_BITS` for 8-bit resampling.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's bicubic kernel with `a = -0.5`.
fn bicubic(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// Per output index: first input index and fixed-point weights (Pillow's `precompute_coeffs`
/// followed by `normalize_coeffs_8bpc`).
fn coefficients(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i64>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let w: Vec<f64> = (xmin..xmax)
                .map(|x| bicubic((x as f64 - center + 0.5) * ss))
                .collect();
            let total: f64 = w.iter().sum();
            let one = (1u64 << PRECISION_BITS) as f64;
            let fixed = w
                .iter()
                .map(|&k| {
                    let k = if total != 0.0 { k / total } else { k };
                    if k < 0.0 {
                        (-0.5 + k * one) as i64
                    } else {
                        (0.5 + k * one) as i64
                    }
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// One separable pass over interleaved RGB rows: resample along x (`horizontal`) or y.
fn pass(src: &[u8], w: usize, h: usize, out: usize, horizontal: bool) -> Vec<u8> {
    let (ow, oh) = if horizontal { (out, h) } else { (w, out) };
    let coeffs = coefficients(if horizontal { w } else { h }, out);
    let mut dst = vec![0u8; ow * oh * 3];
    let half = 1i64 << (PRECISION_BITS - 1);
    for y in 0..oh {
        for x in 0..ow {
            let (start, k) = if horizontal { &coeffs[x] } else { &coeffs[y] };
            for c in 0..3 {
                let mut acc = half;
                for (i, &kk) in k.iter().enumerate() {
                    let (sx, sy) = if horizontal {
                        (start + i, y)
                    } else {
                        (x, start + i)
                    };
                    acc += src[(sy * w + sx) * 3 + c] as i64 * kk;
                }
                dst[(y * ow + x) * 3 + c] = clip8(acc);
            }
        }
    }
    dst
}

/// Resizes interleaved RGB8 pixels to `out_w × out_h` exactly like Pillow 13.0.0's
/// `Image.resize(..., Image.BICUBIC)`, pass order included (see `vertical_pass_first`).
pub fn resize_bicubic_rgb8(
    rgb: &[u8],
    width: u32,
    height: u32,
    out_w: usize,
    out_h: usize,
) -> Result<Vec<u8>> {
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 || out_w == 0 || out_h == 0 {
        candle_core::bail!("cannot resize a {w}×{h} image to {out_w}×{out_h}");
    }
    if rgb.len() != w * h * 3 {
        candle_core::bail!(
            "RGB8 buffer has {} bytes, a {w}×{h} image needs {}",
            rgb.len(),
            w * h * 3
        );
    }
    // Pass order as Pillow chooses it; a pass that keeps its axis' size is skipped.
    let order = if vertical_pass_first(w, h, out_w, out_h) {
        [false, true]
    } else {
        [true, false]
    };
    let mut img = rgb.to_vec();
    let (mut cur_w, mut cur_h) = (w, h);
    for horizontal in order {
        if horizontal && out_w != cur_w {
            img = pass(&img, cur_w, cur_h, out_w, true);
            cur_w = out_w;
        } else if !horizontal && out_h != cur_h {
            img = pass(&img, cur_w, cur_h, out_h, false);
            cur_h = out_h;
        }
    }
    Ok(img)
}

/// Whether Pillow runs the vertical pass first. The two orders round the u8 image between the
/// passes differently (for a 170×250 (w×h) image resized to 192×192, 26 % of the u8 values
/// differ), so this must follow the pinned Pillow, 13.0.0 (`model/tools/requirements.txt`):
/// `ImagingResampleInner` in `src/libImaging/Resample.c` sets
/// `horizontal_first = !((imIn->ysize - ysize) > 0 && (imIn->ysize - ysize) > (imIn->xsize - xsize) * 2)`,
/// comparing the whole source image's height and width (not a crop box's) with the target's:
/// vertical first when the height shrinks by more than twice as many pixels as the width does.
/// Pillow 12.0.0 always ran the horizontal pass first.
fn vertical_pass_first(w: usize, h: usize, out_w: usize, out_h: usize) -> bool {
    let dh = h as i64 - out_h as i64;
    let dw = w as i64 - out_w as i64;
    dh > 0 && dh > 2 * dw
}

/// RGB8 image (any size, interleaved rows) → `(3, S, S)` f32 tensor resized like the Florence-2
/// processor and normalised with ImageNet mean/std.
pub fn preprocess_image(
    rgb: &[u8],
    width: u32,
    height: u32,
    size: usize,
    device: &Device,
) -> Result<Tensor> {
    let resized = resize_bicubic_rgb8(rgb, width, height, size, size)?;
    pixels_from_resized(&resized, size, device)
}

/// The normalised `(3, size, size)` pixels of an RGB image already resized to `size × size`
/// (the second half of [`preprocess_image`]).
pub fn pixels_from_resized(resized: &[u8], size: usize, device: &Device) -> Result<Tensor> {
    if resized.len() != 3 * size * size {
        candle_core::bail!("{} bytes are not a {size}×{size} RGB image", resized.len())
    }
    let mut chw = vec![0f32; 3 * size * size];
    for (i, px) in resized.chunks_exact(3).enumerate() {
        for c in 0..3 {
            // transformers' `rescale` multiplies in f64 and rounds to f32; `normalize` is f32.
            let v = (px[c] as f64 * (1.0 / 255.0)) as f32;
            chw[c * size * size + i] = (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Tensor::from_vec(chw, (3, size, size), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_stays_constant_and_normalises_per_channel() -> Result<()> {
        let rgb: Vec<u8> = (0..7 * 5).flat_map(|_| [200u8, 100, 0]).collect();
        let t = preprocess_image(&rgb, 7, 5, 4, &Device::Cpu)?;
        assert_eq!(t.dims(), &[3, 4, 4]);
        let v = t.to_vec3::<f32>()?;
        for c in 0..3 {
            let want = ([200.0, 100.0, 0.0][c] / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            for row in &v[c] {
                for &x in row {
                    assert!((x - want).abs() < 1e-6);
                }
            }
        }
        Ok(())
    }

    #[test]
    fn same_size_is_identity_and_bad_buffers_are_rejected() -> Result<()> {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7 % 256) as u8).collect();
        assert_eq!(resize_bicubic_rgb8(&rgb, 4, 3, 4, 3)?, rgb);
        let err = resize_bicubic_rgb8(&rgb, 5, 3, 2, 2)
            .unwrap_err()
            .to_string();
        assert!(err.contains("bytes"), "{err}");
        Ok(())
    }
}
