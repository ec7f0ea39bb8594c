//! DaViT's window attention as one inference kernel on channel-last tokens.
//!
//! The composed path pads the grid, partitions it into windows (a copy), applies the `qkv`
//! linear, splits the heads (a copy), runs two batched GEMMs around a softmax, merges the heads
//! (a copy) and the windows (a copy). Since a linear layer acts on each token alone, `qkv` can
//! run on the unpadded grid instead; this kernel then reads each window's queries, keys and
//! values straight from that `(B, H, W, 3C)` tensor, with the `qkv` bias standing in for a
//! padded token (the projection of the zero the reference pads with), and writes each real
//! token's output in place: no copy at all. A task is one band of window rows (disjoint rows
//! of the output), over rayon's threads.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::layers::fast_path::contiguous_f32;

/// The fused attention of `window × window` windows with `heads` heads over a `(B, H, W, 3C)`
/// `qkv` tensor (channels `[q | k | v]`, each `heads × C/heads`), the `qkv` bias `(3C,)` as
/// the padded tokens' projection. Output `(B, H, W, C)`.
pub(super) struct FusedWindowAttention {
    pub window: usize,
    pub heads: usize,
}

impl CustomOp2 for FusedWindowAttention {
    fn name(&self) -> &'static str {
        "davit-window-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let qkv = contiguous_f32(s1, l1, "window attention qkv")?;
        let bias = contiguous_f32(s2, l2, "window attention qkv bias")?;
        let (b, h, w, c3) = l1.shape().dims4()?;
        if c3 % 3 != 0 || bias.len() != c3 || (c3 / 3) % self.heads != 0 || self.window == 0 {
            candle_core::bail!(
                "window attention: qkv {:?}, bias of {} for {} heads, window {}",
                l1.shape().dims(),
                bias.len(),
                self.heads,
                self.window
            )
        }
        let c = c3 / 3;
        let ws = self.window;
        let band = ws * w * c;
        let mut out = vec![0f32; b * h * w * c];
        if out.is_empty() {
            return Ok((CpuStorage::F32(out), Shape::from((b, h, w, c))));
        }
        out.par_chunks_mut(h * w * c)
            .zip(qkv.par_chunks(h * w * c3))
            .for_each(|(out, image)| {
                // The bands of one image: the last one is shorter where `window` does not
                // divide `H`.
                out.par_chunks_mut(band).enumerate().for_each_init(
                    || Scratch::new(ws * ws, c),
                    |scratch, (wy, rows)| {
                        for x0 in (0..w).step_by(ws) {
                            self.window_at(image, bias, (h, w, c), (wy * ws, x0), scratch, rows);
                        }
                    },
                );
            });
        Ok((CpuStorage::F32(out), Shape::from((b, h, w, c))))
    }
}

/// A task's reusable buffers: one window's queries, keys, values and outputs, one head's keys
/// transposed, and a score row.
struct Scratch {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    o: Vec<f32>,
    kt: Vec<f32>,
    p: Vec<f32>,
}

impl Scratch {
    fn new(n: usize, c: usize) -> Self {
        Self {
            q: vec![0.0; n * c],
            k: vec![0.0; n * c],
            v: vec![0.0; n * c],
            o: vec![0.0; n * c],
            kt: vec![0.0; n * c],
            p: vec![0.0; n],
        }
    }
}

impl FusedWindowAttention {
    /// The window whose top-left token is `(y0, x0)`: gathers its tokens (the bias where the
    /// window runs past the grid), attends head by head, and writes the real tokens' outputs
    /// into `rows`, the output rows `y0 .. y0 + window` of this image.
    fn window_at(
        &self,
        image: &[f32],
        bias: &[f32],
        (h, w, c): (usize, usize, usize),
        (y0, x0): (usize, usize),
        s: &mut Scratch,
        rows: &mut [f32],
    ) {
        let ws = self.window;
        let n = ws * ws;
        let hd = c / self.heads;
        let scale = (hd as f32).powf(-0.5);
        // Gather q, k, v of the window as (n, C) rows, channel-contiguous.
        for t in 0..n {
            let (y, x) = (y0 + t / ws, x0 + t % ws);
            let src = if y < h && x < w {
                &image[(y * w + x) * 3 * c..(y * w + x + 1) * 3 * c]
            } else {
                bias
            };
            s.q[t * c..(t + 1) * c].copy_from_slice(&src[..c]);
            s.k[t * c..(t + 1) * c].copy_from_slice(&src[c..2 * c]);
            s.v[t * c..(t + 1) * c].copy_from_slice(&src[2 * c..]);
        }
        for head in 0..self.heads {
            let ch = head * hd..(head + 1) * hd;
            // This head's keys transposed, (hd, n): a query's scores are then axpys over the
            // keys, which vectorise, where dot products of length hd would not.
            for j in 0..n {
                for (d, &v) in s.k[j * c..][ch.clone()].iter().enumerate() {
                    s.kt[d * n + j] = v;
                }
            }
            for i in 0..n {
                let p = &mut s.p[..n];
                p.fill(0.0);
                for (d, &qd) in s.q[i * c..][ch.clone()].iter().enumerate() {
                    let qd = qd * scale;
                    for (p, &k) in p.iter_mut().zip(&s.kt[d * n..(d + 1) * n]) {
                        *p += qd * k;
                    }
                }
                let max = p.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                let mut sum = 0f32;
                for p in p.iter_mut() {
                    *p = (*p - max).exp();
                    sum += *p;
                }
                let inv = 1.0 / sum;
                let oi = &mut s.o[i * c..][ch.clone()];
                oi.fill(0.0);
                for (j, &pj) in s.p[..n].iter().enumerate() {
                    let pj = pj * inv;
                    for (o, v) in oi.iter_mut().zip(&s.v[j * c..][ch.clone()]) {
                        *o += pj * v;
                    }
                }
            }
        }
        for t in 0..n {
            let (dy, x) = (t / ws, x0 + t % ws);
            if y0 + dy < h && x < w {
                rows[(dy * w + x) * c..(dy * w + x + 1) * c]
                    .copy_from_slice(&s.o[t * c..(t + 1) * c]);
            }
        }
    }
}

/// `(B, H, W, 3C)` `qkv` and its bias `(3C,)` → the attention output `(B, H, W, C)` before
/// DaViT's output projection.
pub(super) fn fused_window_attention(
    qkv: &Tensor,
    bias: &Tensor,
    window: usize,
    heads: usize,
) -> Result<Tensor> {
    qkv.contiguous()?
        .apply_op2_no_bwd(&bias.contiguous()?, &FusedWindowAttention { window, heads })
}
