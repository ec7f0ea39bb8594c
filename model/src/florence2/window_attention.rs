//! DaViT's window attention as one inference kernel on channel-last tokens.
//!
//! The composed path pads the grid, partitions it into windows (a copy), applies the `qkv`
//! linear, splits the heads (a copy), runs two batched GEMMs around a softmax, merges the heads
//! (a copy) and the windows (a copy). Since a linear layer acts on each token alone, `qkv` can
//! run on the unpadded grid instead; this kernel then gathers each window's queries, keys and
//! values, head by head, straight from that `(B, H, W, 3C)` tensor into small zero-padded
//! tiles (the `qkv` bias standing in for a padded token: the projection of the zero the
//! reference pads with), multiplies them with the register-tiled [`tile_gemm`] around a
//! softmax, and writes each real token's output in place: no tensor-sized copy at all. A task
//! is one band of window rows (disjoint rows of the output), over rayon's threads.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::layers::fast_path::contiguous_f32;
use crate::layers::tile_gemm::{TILE_COLS, tile_gemm};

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
                    || Scratch::new(ws * ws, c / self.heads),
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

/// A task's reusable buffers for one head of one window, zero-padded to the tile sizes of
/// [`tile_gemm`]: the scaled queries `(n', d')`, the keys transposed `(d', n')`, the values
/// `(n', d')`, the scores `(n', n')` and the outputs `(n', d')`, where `n'` and `d'` are the
/// window's tokens and the head's channels rounded up to [`TILE_COLS`]. The padding stays zero:
/// only the real rows and columns are ever written.
struct Scratch {
    n_pad: usize,
    d_pad: usize,
    q: Vec<f32>,
    kt: Vec<f32>,
    v: Vec<f32>,
    p: Vec<f32>,
    o: Vec<f32>,
}

impl Scratch {
    fn new(n: usize, head_dim: usize) -> Self {
        let n_pad = n.div_ceil(TILE_COLS) * TILE_COLS;
        let d_pad = head_dim.div_ceil(TILE_COLS) * TILE_COLS;
        Self {
            n_pad,
            d_pad,
            q: vec![0.0; n_pad * d_pad],
            kt: vec![0.0; d_pad * n_pad],
            v: vec![0.0; n_pad * d_pad],
            p: vec![0.0; n_pad * n_pad],
            o: vec![0.0; n_pad * d_pad],
        }
    }
}

impl FusedWindowAttention {
    /// The window whose top-left token is `(y0, x0)`: head by head, gathers its tokens' queries,
    /// keys and values (the bias where the window runs past the grid), attends with two tiled
    /// products around a softmax, and writes the real tokens' outputs into `rows`, the output
    /// rows `y0 .. y0 + window` of this image.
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
        let (n_pad, d_pad) = (s.n_pad, s.d_pad);
        let scale = (hd as f32).powf(-0.5);
        let token = |t: usize| {
            let (y, x) = (y0 + t / ws, x0 + t % ws);
            match y < h && x < w {
                true => &image[(y * w + x) * 3 * c..(y * w + x + 1) * 3 * c],
                false => bias,
            }
        };
        for head in 0..self.heads {
            let ch = head * hd;
            for t in 0..n {
                let src = token(t);
                for (q, &v) in s.q[t * d_pad..][..hd].iter_mut().zip(&src[ch..ch + hd]) {
                    *q = v * scale;
                }
                for (d, &v) in src[c + ch..c + ch + hd].iter().enumerate() {
                    s.kt[d * n_pad + t] = v;
                }
                s.v[t * d_pad..][..hd].copy_from_slice(&src[2 * c + ch..2 * c + ch + hd]);
            }
            tile_gemm(&s.q, &s.kt, &mut s.p, (n_pad, d_pad, n_pad));
            for row in s.p.chunks_exact_mut(n_pad).take(n) {
                let (real, padded) = row.split_at_mut(n);
                let max = real.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                let mut sum = 0f32;
                for p in real.iter_mut() {
                    *p = (*p - max).exp();
                    sum += *p;
                }
                let inv = 1.0 / sum;
                for p in real.iter_mut() {
                    *p *= inv;
                }
                padded.fill(0.0);
            }
            tile_gemm(&s.p, &s.v, &mut s.o, (n_pad, n_pad, d_pad));
            for t in 0..n {
                let (dy, x) = (t / ws, x0 + t % ws);
                if y0 + dy < h && x < w {
                    rows[(dy * w + x) * c + ch..][..hd].copy_from_slice(&s.o[t * d_pad..][..hd]);
                }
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
