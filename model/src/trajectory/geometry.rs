//! Per-call geometric precomputation: bilinear feature sampling, the encoder's kNN graph and
//! the decoder's Morton window plans (all computed from the input anchors).

use candle_core::{D, DType, Device, Result, Tensor};

use crate::morton::{AxisOrder, WindowPartition, morton_codes, sort_permutation};

/// Additive attention bias where a key is not allowed.
const MASKED: f32 = -1e9;

/// Bilinearly samples a feature grid `(B, Gh, Gw, D)` at normalised locations `uv (B, N, 2)`
/// in `[0, 1]²` → `(B, N, D)`.
///
/// Cell `(r, c)` is centred at `uv = ((c + ½)/Gw, (r + ½)/Gh)` (see [`crate::lifting`]), so
/// sampling at a cell centre returns that cell's feature exactly. Locations outside the
/// centres are clamped to the border cells. Built from `index_select` and constant weights, so
/// gradients flow into the features (not into `uv`).
pub fn bilinear_sample_grid(features: &Tensor, uv: &Tensor) -> Result<Tensor> {
    let (b, gh, gw, d) = features.dims4()?;
    let (bu, n, two) = uv.dims3()?;
    if bu != b || two != 2 {
        candle_core::bail!(
            "bilinear_sample_grid: uv has shape {:?}, expected ({b}, N, 2)",
            uv.dims()
        );
    }
    let uv = uv.to_dtype(DType::F32)?.to_vec3::<f32>()?;
    let mut idx = [const { Vec::new() }; 4];
    let mut wts = [const { Vec::new() }; 4];
    for (bi, rows) in uv.iter().enumerate() {
        for p in rows {
            let x = (p[0] as f64 * gw as f64 - 0.5).clamp(0.0, (gw - 1) as f64);
            let y = (p[1] as f64 * gh as f64 - 0.5).clamp(0.0, (gh - 1) as f64);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(gw - 1), (y0 + 1).min(gh - 1));
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            let base = bi * gh * gw;
            let corners = [
                (y0, x0, (1.0 - fx) * (1.0 - fy)),
                (y0, x1, fx * (1.0 - fy)),
                (y1, x0, (1.0 - fx) * fy),
                (y1, x1, fx * fy),
            ];
            for (c, (r, col, w)) in corners.into_iter().enumerate() {
                idx[c].push((base + r * gw + col) as u32);
                wts[c].push(w as f32);
            }
        }
    }
    let dev = features.device();
    let flat = features.reshape((b * gh * gw, d))?;
    let mut out: Option<Tensor> = None;
    for c in 0..4 {
        let i = Tensor::from_vec(std::mem::take(&mut idx[c]), b * n, dev)?;
        let w = Tensor::from_vec(std::mem::take(&mut wts[c]), (b * n, 1), dev)?
            .to_dtype(features.dtype())?;
        let term = flat.index_select(&i, 0)?.broadcast_mul(&w)?;
        out = Some(match out {
            None => term,
            Some(acc) => (acc + term)?,
        });
    }
    out.expect("four corners").reshape((b, n, d))
}

/// Brute-force `k` nearest neighbours (self included, nearest first) of each point.
pub fn knn(points: &[[f32; 3]], k: usize) -> Vec<usize> {
    let n = points.len();
    let k = k.min(n);
    let mut out = Vec::with_capacity(n * k);
    let mut dist: Vec<(f32, usize)> = Vec::with_capacity(n);
    for p in points {
        dist.clear();
        dist.extend(points.iter().enumerate().map(|(j, q)| {
            let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            (d, j)
        }));
        dist.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.extend(dist[..k].iter().map(|&(_, j)| j));
    }
    out
}

/// Points of a `(B, N, 3)` tensor as nested vectors.
pub(crate) fn points_of(t: &Tensor) -> Result<Vec<Vec<[f32; 3]>>> {
    Ok(t.to_dtype(DType::F32)?
        .to_vec3::<f32>()?
        .into_iter()
        .map(|rows| rows.into_iter().map(|p| [p[0], p[1], p[2]]).collect())
        .collect())
}

/// The encoder's kNN graph as tensors.
#[derive(Clone, Debug)]
pub struct KnnGraph {
    /// Neighbour count `k` (≤ N).
    pub k: usize,
    /// `(B·N·k,)` u32 indices into the flattened `(B·N, ·)` tokens.
    pub index: Tensor,
    /// Relative offsets `q̃_j − q̃_i` in metres, `(B, N, k, 3)`.
    pub offsets: Tensor,
}

impl KnnGraph {
    /// Builds the graph over centred anchors `(B, N, 3)`.
    pub fn new(centred: &Tensor, k: usize) -> Result<Self> {
        let (b, n, _) = centred.dims3()?;
        let k = k.min(n).max(1);
        let pts = points_of(centred)?;
        let mut index = Vec::with_capacity(b * n * k);
        for (bi, p) in pts.iter().enumerate() {
            index.extend(knn(p, k).into_iter().map(|j| (bi * n + j) as u32));
        }
        let index = Tensor::from_vec(index, b * n * k, centred.device())?;
        let flat = centred.reshape((b * n, 3))?;
        let neighbours = flat.index_select(&index, 0)?.reshape((b, n, k, 3))?;
        let offsets = neighbours.broadcast_sub(&centred.unsqueeze(2)?)?;
        Ok(Self { k, index, offsets })
    }
}

/// One serialised-window layout of the `N` anchors for the whole batch.
#[derive(Clone, Debug)]
pub struct WindowPlan {
    /// Axis order of the Morton curve.
    pub order: AxisOrder,
    /// Roll before partitioning (0 or `P/2`).
    pub shift: usize,
    /// Window size `P`.
    pub window: usize,
    /// Windows per batch element.
    pub num_windows: usize,
    /// `(B·W·P,)` u32 indices into flattened `(B·N, ·)` tokens (padding slots point at anchor 0).
    pub gather: Tensor,
    /// `(B·N,)` u32 indices into the flattened `(B·W·P, ·)` slots, restoring anchor order.
    pub scatter: Tensor,
    /// `(B, W, P, P)` additive mask (padding and wrapped segments), `None` when all-dense.
    pub mask: Option<Tensor>,
}

impl WindowPlan {
    /// Plans windows of `window` anchors along the Morton curve of each batch element.
    pub fn new(
        anchors: &[Vec<[f32; 3]>],
        bits: u32,
        order: AxisOrder,
        window: usize,
        shifted: bool,
        device: &Device,
    ) -> Result<Self> {
        let b = anchors.len();
        let n = anchors.first().map_or(0, Vec::len);
        let window = window.min(n).max(1);
        let shift = if shifted { window / 2 } else { 0 };
        let num_windows = n.div_ceil(window).max(1);
        let slots = num_windows * window;
        let mut gather = Vec::with_capacity(b * slots);
        let mut scatter = Vec::with_capacity(b * n);
        let mut mask = Vec::with_capacity(b * num_windows * window * window);
        let mut dense = true;
        for (bi, pts) in anchors.iter().enumerate() {
            let perm = sort_permutation(&morton_codes(pts, bits, order));
            let part = WindowPartition::new(&perm, window, shift);
            dense &= part.is_dense();
            gather.extend(part.slots.iter().map(|s| (bi * n + s.unwrap_or(0)) as u32));
            scatter.extend(part.slot_of.iter().map(|&s| (bi * slots + s) as u32));
            for w in 0..num_windows {
                for q in 0..window {
                    for k in 0..window {
                        let ok = part.allowed(w * window + q, w * window + k);
                        mask.push(if ok { 0.0 } else { MASKED });
                    }
                }
            }
        }
        let mask = if dense {
            None
        } else {
            Some(Tensor::from_vec(
                mask,
                (b, num_windows, window, window),
                device,
            )?)
        };
        Ok(Self {
            order,
            shift,
            window,
            num_windows,
            gather: Tensor::from_vec(gather, b * slots, device)?,
            scatter: Tensor::from_vec(scatter, b * n, device)?,
            mask,
        })
    }
}

/// Per-axis unit-cube normalisation `q̂` of `(B, N, 3)` anchors, as a tensor.
pub fn unit_cube_tensor(anchors: &Tensor) -> Result<Tensor> {
    let lo = anchors.min_keepdim(1)?;
    let hi = anchors.max_keepdim(1)?;
    let extent = (hi - &lo)?;
    // Axes with zero extent map to 0: divide by 1 there.
    let safe = extent.gt(0.0)?.where_cond(&extent, &extent.ones_like()?)?;
    anchors.broadcast_sub(&lo)?.broadcast_div(&safe)
}

/// Centres anchors `(B, N, 3)` on their mean: `q̃ = q − mean_j q_j`.
pub fn centre(anchors: &Tensor) -> Result<Tensor> {
    anchors.broadcast_sub(&anchors.mean_keepdim(D::Minus2)?)
}
