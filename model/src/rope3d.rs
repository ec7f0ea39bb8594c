//! 3D rotary position embeddings (as in 3D FlowMatch Actor), built from basic differentiable ops.
//!
//! A head of width `C` is split into `dx = dy = ⌊C/3⌋` (rounded down to even) channels for the
//! x and y coordinates and the rest, `dz`, for z. Within each axis block the adjacent channel
//! pairs `(2i, 2i+1)` of the queries and keys (never the values) are rotated by
//! `θ = p_axis · ω_i`, `ω_i = 10000^(-2i/d_axis)` rad/m by default (a [`RopeBand`] sets
//! another band), with positions in metres. When `dz` is odd its
//! last channel is left unrotated. Because `R(θ_q)ᵀ R(θ_k) = R(θ_k - θ_q)`, the attention score
//! of a query and a key depends only on the difference of their positions.

use candle_core::{D, Device, Result, Tensor};
use serde::{Deserialize, Serialize};

/// The frequencies of the rotated pairs of one axis block: `ω_i = max_frequency ·
/// base^(-2i/d_axis)` radians per metre.
///
/// 3D FlowMatch Actor's band ([`RopeBand::default`]: 1 rad/m down by a factor of 10⁴) turns a
/// centimetre into a hundredth of a radian: attention scores barely change over a tabletop,
/// and a small denoiser cannot learn where things are. A band from tens of rad/m (a wavelength
/// of a few centimetres) down to about 1 rad/m (the workspace) resolves both.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RopeBand {
    /// Frequency of the first pair of every axis block, radians per metre.
    pub max_frequency: f64,
    /// Ratio spanned by the pairs of an axis block of width `d_axis` over `d_axis / 2` pairs.
    pub base: f64,
}

impl Default for RopeBand {
    /// 3D FlowMatch Actor's: positions in metres, `ω_i = 10000^(-2i/d)`.
    fn default() -> Self {
        Self {
            max_frequency: 1.0,
            base: 10000.0,
        }
    }
}

impl RopeBand {
    /// A tabletop band: 100 rad/m (6 cm wavelength) down by a factor of 100.
    pub const TABLETOP: RopeBand = RopeBand {
        max_frequency: 100.0,
        base: 100.0,
    };

    /// Error text unless both values are finite and positive.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.max_frequency > 0.0
            && self.base > 0.0
            && self.max_frequency.is_finite()
            && self.base.is_finite()
        {
            Ok(())
        } else {
            Err(format!(
                "3D RoPE band needs a positive max_frequency and base, got {} and {}",
                self.max_frequency, self.base
            ))
        }
    }
}

/// Channel split of one attention head between the x, y and z coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rope3d {
    head_dim: usize,
    dx: usize,
    dz: usize,
    band: RopeBand,
}

/// Precomputed `cos θ` / `sin θ` of shape `(B, 1, N, pairs, 1)` for `N` token positions.
#[derive(Clone, Debug)]
pub struct RopeTables {
    cos: Tensor,
    sin: Tensor,
}

impl Rope3d {
    /// The split for a head of `head_dim` channels (at least 6 so that every axis gets a pair).
    pub fn new(head_dim: usize) -> Result<Self> {
        Self::with_band(head_dim, RopeBand::default())
    }

    /// The split for a head of `head_dim` channels with the frequencies of `band`.
    pub fn with_band(head_dim: usize, band: RopeBand) -> Result<Self> {
        band.validate().map_err(candle_core::Error::Msg)?;
        if head_dim < 6 {
            candle_core::bail!("3D RoPE needs a head dimension of at least 6, got {head_dim}");
        }
        let mut dx = head_dim / 3;
        dx -= dx % 2;
        Ok(Self {
            head_dim,
            dx,
            dz: head_dim - 2 * dx,
            band,
        })
    }

    /// Channels given to the (x, y, z) axes; `dx == dy`.
    pub fn axis_dims(&self) -> [usize; 3] {
        [self.dx, self.dx, self.dz]
    }

    /// Number of rotated channel pairs.
    pub fn pairs(&self) -> usize {
        self.dx + self.dz / 2
    }

    /// Per-pair frequencies `ω` in channel order (x block, y block, z block).
    fn frequencies(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.pairs());
        for d in self.axis_dims() {
            for i in 0..d / 2 {
                let b = &self.band;
                out.push((b.max_frequency * b.base.powf(-2.0 * i as f64 / d as f64)) as f32);
            }
        }
        out
    }

    /// Rotation tables for positions `(B, N, 3)` in metres.
    pub fn tables(&self, positions: &Tensor) -> Result<RopeTables> {
        let (b, n, three) = positions.dims3()?;
        if three != 3 {
            candle_core::bail!(
                "3D RoPE positions must be (B, N, 3), got {:?}",
                positions.dims()
            );
        }
        let dev = positions.device();
        let [dx, dy, dz] = self.axis_dims();
        // (pairs, 3) selection of the coordinate for every pair, times its frequency.
        let freqs = self.frequencies();
        let mut sel = vec![0f32; self.pairs() * 3];
        let mut row = 0;
        for (axis, d) in [dx, dy, dz].into_iter().enumerate() {
            for _ in 0..d / 2 {
                sel[row * 3 + axis] = freqs[row];
                row += 1;
            }
        }
        let sel = Tensor::from_vec(sel, (self.pairs(), 3), dev)?.to_dtype(positions.dtype())?;
        // θ: (B, N, pairs) = positions · selᵀ
        let theta = positions.broadcast_matmul(&sel.t()?)?;
        let theta = theta.reshape((b, 1, n, self.pairs(), 1))?;
        Ok(RopeTables {
            cos: theta.cos()?,
            sin: theta.sin()?,
        })
    }

    /// Identity tables (no rotation) for `n` tokens that carry no position (language tokens).
    pub fn identity_tables(
        &self,
        batch: usize,
        n: usize,
        dtype: candle_core::DType,
        dev: &Device,
    ) -> Result<RopeTables> {
        let shape = (batch, 1, n, self.pairs(), 1);
        Ok(RopeTables {
            cos: Tensor::ones(shape, dtype, dev)?,
            sin: Tensor::zeros(shape, dtype, dev)?,
        })
    }

    /// Rotates `x: (B, heads, N, head_dim)` (queries or keys) by the tables of its `N` tokens.
    pub fn apply(&self, x: &Tensor, tables: &RopeTables) -> Result<Tensor> {
        let (b, h, n, c) = x.dims4()?;
        if c != self.head_dim {
            candle_core::bail!("3D RoPE built for head dim {}, got {c}", self.head_dim);
        }
        let rot = 2 * self.pairs();
        let pairs = x
            .narrow(D::Minus1, 0, rot)?
            .reshape((b, h, n, self.pairs(), 2))?;
        let x0 = pairs.narrow(D::Minus1, 0, 1)?;
        let x1 = pairs.narrow(D::Minus1, 1, 1)?;
        let (cos, sin) = (&tables.cos, &tables.sin);
        let y0 = (x0.broadcast_mul(cos)? - x1.broadcast_mul(sin)?)?;
        let y1 = (x0.broadcast_mul(sin)? + x1.broadcast_mul(cos)?)?;
        let rotated = Tensor::cat(&[y0, y1], D::Minus1)?.reshape((b, h, n, rot))?;
        if rot == c {
            Ok(rotated)
        } else {
            Tensor::cat(&[rotated, x.narrow(D::Minus1, rot, c - rot)?], D::Minus1)
        }
    }
}

impl RopeTables {
    /// Concatenates the tables of two token sets along the token axis.
    pub fn cat(&self, other: &RopeTables) -> Result<RopeTables> {
        Ok(RopeTables {
            cos: Tensor::cat(&[&self.cos, &other.cos], 2)?,
            sin: Tensor::cat(&[&self.sin, &other.sin], 2)?,
        })
    }

    /// Number of tokens covered.
    pub fn len(&self) -> usize {
        self.cos.dims()[2]
    }

    /// Whether the tables cover no token.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Var};

    fn scores(rope: &Rope3d, q: &Tensor, k: &Tensor, pq: &Tensor, pk: &Tensor) -> Result<Tensor> {
        let q = rope.apply(q, &rope.tables(pq)?)?;
        let k = rope.apply(k, &rope.tables(pk)?)?;
        q.matmul(&k.t()?)
    }

    #[test]
    fn split_matches_the_3dfa_rule() -> Result<()> {
        assert_eq!(Rope3d::new(60)?.axis_dims(), [20, 20, 20]);
        assert_eq!(Rope3d::new(16)?.axis_dims(), [4, 4, 8]);
        assert_eq!(Rope3d::new(57)?.axis_dims(), [18, 18, 21]);
        assert!(Rope3d::new(4).is_err());
        Ok(())
    }

    #[test]
    fn scores_are_invariant_to_a_common_translation() -> Result<()> {
        let dev = Device::Cpu;
        for d in [16usize, 57] {
            let rope = Rope3d::new(d)?;
            let q = Tensor::arange(0f32, (2 * 5 * d) as f32, &dev)?
                .reshape((1, 2, 5, d))?
                .sin()?;
            let k = Tensor::arange(0f32, (2 * 7 * d) as f32, &dev)?
                .reshape((1, 2, 7, d))?
                .cos()?;
            let pq = (Tensor::arange(0f32, 15.0, &dev)?.reshape((1, 5, 3))? * 0.07)?.sin()?;
            let pk = (Tensor::arange(0f32, 21.0, &dev)?.reshape((1, 7, 3))? * 0.3)?.cos()?;
            let shift = Tensor::new(&[[[0.4f32, -1.3, 0.25]]], &dev)?;
            let a = scores(&rope, &q, &k, &pq, &pk)?;
            let b = scores(
                &rope,
                &q,
                &k,
                &pq.broadcast_add(&shift)?,
                &pk.broadcast_add(&shift)?,
            )?;
            let err = (&a - &b)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(
                err < 1e-4,
                "head dim {d}: translation changed scores by {err}"
            );
            // Not a no-op: moving only the keys changes the scores.
            let c = scores(&rope, &q, &k, &pq, &pk.broadcast_add(&shift)?)?;
            let moved = (&a - &c)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(
                moved > 1e-2,
                "head dim {d}: RoPE did not depend on position"
            );
        }
        Ok(())
    }

    #[test]
    fn rotation_preserves_norms_identity_tables_are_a_no_op_and_gradients_flow() -> Result<()> {
        let dev = Device::Cpu;
        let rope = Rope3d::new(12)?;
        let x = Var::from_tensor(
            &Tensor::arange(0f32, 48.0, &dev)?
                .reshape((1, 1, 4, 12))?
                .sin()?,
        )?;
        let p = Tensor::new(
            &[[
                [0.1f32, 0.2, 0.3],
                [1.0, -2.0, 0.5],
                [0.0, 0.0, 0.0],
                [3.0, 1.0, -1.0],
            ]],
            &dev,
        )?;
        let y = rope.apply(x.as_tensor(), &rope.tables(&p)?)?;
        let n0 = x.as_tensor().sqr()?.sum(D::Minus1)?;
        let n1 = y.sqr()?.sum(D::Minus1)?;
        let err = (n0 - n1)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(err < 1e-4);
        let id = rope.identity_tables(1, 4, DType::F32, &dev)?;
        let same = rope.apply(x.as_tensor(), &id)?;
        let err = (same - x.as_tensor())?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert_eq!(err, 0.0);
        let grads = (y * 3.0)?.sum_all()?.backward()?;
        let g = grads.get(x.as_tensor()).expect("gradient reaches x");
        assert!(g.abs()?.sum_all()?.to_scalar::<f32>()? > 1e-3);
        Ok(())
    }

    #[test]
    fn a_band_sets_the_frequencies_and_the_tabletop_band_resolves_a_centimetre() -> Result<()> {
        let dev = Device::Cpu;
        let default = Rope3d::new(16)?;
        let tabletop = Rope3d::with_band(16, RopeBand::TABLETOP)?;
        // Head 16: x and y get 2 pairs, z 4.
        let f = tabletop.frequencies();
        let want = [
            100.0,
            10.0,
            100.0,
            10.0,
            100.0,
            31.622_776,
            10.0,
            3.162_277_6,
        ];
        for (g, w) in f.iter().zip(want) {
            assert!((g - w).abs() < 1e-3 * w, "{f:?}");
        }
        assert_eq!(default.frequencies()[0], 1.0);
        assert!(
            Rope3d::with_band(
                16,
                RopeBand {
                    max_frequency: 0.0,
                    base: 10.0
                }
            )
            .is_err()
        );
        // Moving a key by 1 cm along x changes the scores far more with the tabletop band.
        let q = Tensor::arange(0f32, 16.0, &dev)?
            .reshape((1, 1, 1, 16))?
            .cos()?;
        let k = Tensor::arange(0f32, 16.0, &dev)?
            .reshape((1, 1, 1, 16))?
            .sin()?;
        let at = Tensor::new(&[[[0.3f32, 0.1, 0.2]]], &dev)?;
        let moved = Tensor::new(&[[[0.31f32, 0.1, 0.2]]], &dev)?;
        let change = |rope: &Rope3d| -> Result<f32> {
            let a = scores(rope, &q, &k, &at, &at)?;
            let b = scores(rope, &q, &k, &at, &moved)?;
            (a - b)?.abs()?.max_all()?.to_scalar::<f32>()
        };
        let (small, large) = (change(&default)?, change(&tabletop)?);
        assert!(
            large > 50.0 * small,
            "1 cm: {small} (default) vs {large} (tabletop)"
        );
        Ok(())
    }
}
