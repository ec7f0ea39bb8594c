//! Lifting 2D patch tokens and anchor points into the robot base frame.
//!
//! Pixel convention: pixel `(x, y)` has its centre at the continuous coordinate `(x, y)` (as
//! OpenCV intrinsics assume). A `G×G` grid over a `W×H` image has cells of `W/G × H/G` pixels;
//! cell `(row, col)` is centred at `u = (col + ½)·W/G − ½`, `v = (row + ½)·H/G − ½`, and its
//! normalised image location is `uv = ((u + ½)/W, (v + ½)/H) = ((col + ½)/G, (row + ½)/G)`.
//! Cells are listed row-major (`index = row·G + col`), matching a `(G, G, D)` feature map.
//!
//! Following the appendix, a cell's depth is the bilinear interpolation of the four depth
//! samples around its centre; invalid samples (0 or non-finite) are left out and the weights
//! of the valid ones renormalised. A cell with no valid neighbour is flagged invalid and placed
//! on its pixel ray at the median valid depth of the grid, so that it still has a plausible
//! position for drawing. The policy leaves invalid cells out of every 3D computation (see
//! [`LiftedGrid::valid_indices`]); a view with no valid cell at all is
//! [`ModelError::NoValidDepth`].

use candle_core::{Device, Result, Tensor};
use nalgebra::Point3;

use crate::error::{ModelError, ModelResult};
use crate::observation::CameraView;

/// Continuous pixel coordinate of the centre of grid cell `(row, col)`.
pub fn patch_centre_pixel(
    width: u32,
    height: u32,
    grid: usize,
    row: usize,
    col: usize,
) -> [f64; 2] {
    let g = grid as f64;
    [
        (col as f64 + 0.5) * width as f64 / g - 0.5,
        (row as f64 + 0.5) * height as f64 / g - 0.5,
    ]
}

/// Normalised image location in `[0, 1]²` of the continuous pixel coordinate `(u, v)`.
pub fn pixel_to_uv(width: u32, height: u32, u: f64, v: f64) -> [f64; 2] {
    [(u + 0.5) / width as f64, (v + 0.5) / height as f64]
}

/// Bilinear depth at continuous pixel `(u, v)` over the valid ones of its four neighbours.
///
/// Coordinates are clamped to the image. Returns `None` when no neighbour has valid depth.
pub fn bilinear_depth(view: &CameraView, u: f64, v: f64) -> Option<f64> {
    let (w, h) = (view.width as f64, view.height as f64);
    let u = u.clamp(0.0, w - 1.0);
    let v = v.clamp(0.0, h - 1.0);
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    let x1 = (x0 + 1.0).min(w - 1.0);
    let y1 = (y0 + 1.0).min(h - 1.0);
    let corners = [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x1, y0, fx * (1.0 - fy)),
        (x0, y1, (1.0 - fx) * fy),
        (x1, y1, fx * fy),
    ];
    let (mut sum, mut wsum, mut plain, mut count) = (0.0, 0.0, 0.0, 0usize);
    for (x, y, wt) in corners {
        if let Some(d) = view.depth_at(x as u32, y as u32) {
            sum += wt * d as f64;
            wsum += wt;
            plain += d as f64;
            count += 1;
        }
    }
    if count == 0 {
        None
    } else if wsum > 1e-12 {
        Some(sum / wsum)
    } else {
        // Only zero-weight neighbours are valid (centre exactly on an invalid sample's row or
        // column): fall back to their plain mean.
        Some(plain / count as f64)
    }
}

/// Base-frame point seen at continuous pixel `(u, v)` at optical depth `depth` (metres).
pub fn unproject(view: &CameraView, u: f64, v: f64, depth: f64) -> Point3<f64> {
    let p_cam = Point3::new(
        (u - view.cx) / view.fx * depth,
        (v - view.cy) / view.fy * depth,
        depth,
    );
    view.t_base_cam * p_cam
}

/// Pixel `(u, v)` and optical depth of a base-frame point; `None` behind the camera.
pub fn project(view: &CameraView, p_base: &Point3<f64>) -> Option<[f64; 3]> {
    let p: Point3<f64> = view.t_base_cam.inverse_transform_point(p_base);
    (p.z > 1e-9).then(|| {
        [
            view.fx * p.x / p.z + view.cx,
            view.fy * p.y / p.z + view.cy,
            p.z,
        ]
    })
}

/// A `G×G` grid of image points lifted into the robot base frame (row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct LiftedGrid {
    /// Grid side `G`.
    pub grid: usize,
    /// Continuous pixel coordinates of the cell centres, `G²` entries.
    pub pixels: Vec<[f64; 2]>,
    /// Normalised image locations in `[0, 1]²`.
    pub uv: Vec<[f32; 2]>,
    /// Base-frame positions in metres.
    pub positions: Vec<[f32; 3]>,
    /// Whether the cell had valid depth (invalid cells sit at the median depth on their ray,
    /// a position for drawing only).
    pub valid: Vec<bool>,
}

/// Lifts the `grid×grid` cell centres of `view` into the base frame.
///
/// Used both for VLM patch tokens (grid = the encoder's patch grid, 24 for Florence-2) and
/// for the trajectory anchors `q⁽⁰⁾` (grid = 20 on the front view, see [`lift_anchors`]).
pub fn lift_grid(view: &CameraView, grid: usize) -> ModelResult<LiftedGrid> {
    view.validate()?;
    if grid == 0 {
        return Err(ModelError::Lifting {
            view: view.name.clone(),
            reason: "grid size is 0".into(),
        });
    }
    let n = grid * grid;
    let mut pixels = Vec::with_capacity(n);
    let mut depths = Vec::with_capacity(n);
    for row in 0..grid {
        for col in 0..grid {
            let px = patch_centre_pixel(view.width, view.height, grid, row, col);
            depths.push(bilinear_depth(view, px[0], px[1]));
            pixels.push(px);
        }
    }
    let mut valid_depths: Vec<f64> = depths.iter().flatten().copied().collect();
    if valid_depths.is_empty() {
        return Err(ModelError::NoValidDepth {
            view: view.name.clone(),
            points: n,
        });
    }
    valid_depths.sort_by(f64::total_cmp);
    let median = valid_depths[valid_depths.len() / 2];
    let mut out = LiftedGrid {
        grid,
        pixels: Vec::with_capacity(n),
        uv: Vec::with_capacity(n),
        positions: Vec::with_capacity(n),
        valid: Vec::with_capacity(n),
    };
    for (px, d) in pixels.into_iter().zip(depths) {
        let p = unproject(view, px[0], px[1], d.unwrap_or(median));
        let uv = pixel_to_uv(view.width, view.height, px[0], px[1]);
        out.pixels.push(px);
        out.uv.push([uv[0] as f32, uv[1] as f32]);
        out.positions.push([p.x as f32, p.y as f32, p.z as f32]);
        out.valid.push(d.is_some());
    }
    Ok(out)
}

/// The trajectory denoiser's point anchors `q⁽⁰⁾`: the `grid×grid` (paper: 20×20) image grid
/// of the front view lifted into the base frame, with their `uv`.
pub fn lift_anchors(front: &CameraView, grid: usize) -> ModelResult<LiftedGrid> {
    lift_grid(front, grid)
}

impl LiftedGrid {
    /// Row-major indices of the cells with valid depth.
    pub fn valid_indices(&self) -> Vec<usize> {
        (0..self.valid.len()).filter(|&i| self.valid[i]).collect()
    }

    /// Positions of the cells `rows` (e.g. [`LiftedGrid::valid_indices`]) as `(rows, 3)`.
    pub fn positions_of(&self, rows: &[usize], device: &Device) -> Result<Tensor> {
        let flat: Vec<f32> = rows.iter().flat_map(|&i| self.positions[i]).collect();
        Tensor::from_vec(flat, (rows.len(), 3), device)
    }

    /// Normalised image locations of the cells `rows` as `(rows, 2)`.
    pub fn uv_of(&self, rows: &[usize], device: &Device) -> Result<Tensor> {
        let flat: Vec<f32> = rows.iter().flat_map(|&i| self.uv[i]).collect();
        Tensor::from_vec(flat, (rows.len(), 2), device)
    }

    /// Positions as a `(G², 3)` f32 tensor.
    pub fn positions_tensor(&self, device: &Device) -> Result<Tensor> {
        let flat: Vec<f32> = self.positions.iter().flatten().copied().collect();
        Tensor::from_vec(flat, (self.positions.len(), 3), device)
    }

    /// Normalised image locations as a `(G², 2)` f32 tensor.
    pub fn uv_tensor(&self, device: &Device) -> Result<Tensor> {
        let flat: Vec<f32> = self.uv.iter().flatten().copied().collect();
        Tensor::from_vec(flat, (self.uv.len(), 2), device)
    }

    /// Validity as a `(G²,)` f32 tensor of ones and zeros.
    pub fn mask_tensor(&self, device: &Device) -> Result<Tensor> {
        let flat: Vec<f32> = self.valid.iter().map(|&v| v as u8 as f32).collect();
        Tensor::from_vec(flat, self.valid.len(), device)
    }
}

/// Stacks lifted grids of equal size into batched `(positions (B,N,3), uv (B,N,2), mask (B,N))`.
pub fn stack_grids(grids: &[LiftedGrid], device: &Device) -> Result<(Tensor, Tensor, Tensor)> {
    let mut pos = Vec::with_capacity(grids.len());
    let mut uv = Vec::with_capacity(grids.len());
    let mut mask = Vec::with_capacity(grids.len());
    for g in grids {
        pos.push(g.positions_tensor(device)?);
        uv.push(g.uv_tensor(device)?);
        mask.push(g.mask_tensor(device)?);
    }
    Ok((
        Tensor::stack(&pos, 0)?,
        Tensor::stack(&uv, 0)?,
        Tensor::stack(&mask, 0)?,
    ))
}
