//! DaViT's channel attention as one inference kernel: every group of `C/G` channels attends
//! over channels, the `N` token positions being the features.
//!
//! The composed path permutes `qkv` to `(3, B, G, C/G, N)` (a copy) and the output back (a
//! copy). Here each group's queries, keys and values stay where the `qkv` linear wrote them,
//! columns of the `(N, 3C)` rows, and three strided GEMMs per group read them in place
//! ([`sgemm_strided`]): `S = QᵀK / √N`, a row softmax of the small `S`, and `out = V·Sᵀ`
//! written straight into the group's columns of the `(N, C)` output.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

use crate::layers::blas::{Strided, sgemm_strided};
use crate::layers::fast_path::contiguous_f32;

/// The fused channel attention of `groups` groups over a `(B, N, 3C)` `qkv` tensor (channels
/// `[q | k | v]`). Output `(B, N, C)`.
struct FusedChannelAttention {
    groups: usize,
}

impl CustomOp1 for FusedChannelAttention {
    fn name(&self) -> &'static str {
        "davit-channel-attention"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let qkv = contiguous_f32(s, l, "channel attention qkv")?;
        let (b, n, c3) = l.shape().dims3()?;
        if c3 % 3 != 0 || self.groups == 0 || (c3 / 3) % self.groups != 0 {
            candle_core::bail!(
                "channel attention: qkv {:?} for {} groups",
                l.shape().dims(),
                self.groups
            )
        }
        let c = c3 / 3;
        let cg = c / self.groups;
        let scale = (n as f32).powf(-0.5);
        let mut out = vec![0f32; b * n * c];
        let mut scores = vec![0f32; cg * cg];
        let square = Strided {
            offset: 0,
            rows: cg,
            cols: cg,
            ld: cg,
        };
        for img in 0..b {
            let image = &qkv[img * n * c3..(img + 1) * n * c3];
            let dst = &mut out[img * n * c..(img + 1) * n * c];
            for g in 0..self.groups {
                let part = |which: usize| Strided {
                    offset: which * c + g * cg,
                    rows: n,
                    cols: cg,
                    ld: c3,
                };
                // S (cg×cg) = Qᵀ·K over the N positions.
                sgemm_strided(
                    image,
                    part(0),
                    true,
                    image,
                    part(1),
                    false,
                    &mut scores,
                    square,
                    scale,
                    0.0,
                )?;
                for row in scores.chunks_exact_mut(cg) {
                    let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                    let mut sum = 0f32;
                    for v in row.iter_mut() {
                        *v = (*v - max).exp();
                        sum += *v;
                    }
                    let inv = 1.0 / sum;
                    row.iter_mut().for_each(|v| *v *= inv);
                }
                // out (N×cg) = V·Sᵀ, into the group's columns.
                let group_out = Strided {
                    offset: g * cg,
                    rows: n,
                    cols: cg,
                    ld: c,
                };
                sgemm_strided(
                    image,
                    part(2),
                    false,
                    &scores,
                    square,
                    true,
                    dst,
                    group_out,
                    1.0,
                    0.0,
                )?;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, n, c))))
    }
}

/// `(B, N, 3C)` `qkv` → the channel attention's output `(B, N, C)` before DaViT's output
/// projection.
pub(super) fn fused_channel_attention(qkv: &Tensor, groups: usize) -> Result<Tensor> {
    qkv.contiguous()?
        .apply_op1_no_bwd(&FusedChannelAttention { groups })
}
