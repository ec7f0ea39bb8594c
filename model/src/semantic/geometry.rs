//! Object geometry per patch cell, the semantic stage's second target: which way the object
//! a cell shows is turned in the image, and where in the image that object's centre lies.
//!
//! Not in the paper (see [`crate::semantic`]). Class fractions teach the tokens *what* a patch
//! shows; a grasp also needs a block's heading (the fingers must straddle it) and its centre to
//! better than a patch. Per cell, for the task object covering most of its pixels:
//! - the heading `φ` of the object's x axis in the image at its centre, as `(cos 4φ, sin 4φ)`
//!   (a square block looks the same after a quarter turn). Only upright bodies have a heading
//!   here; a body standing on its side (a lying marker or bottle) has none and its cells are
//!   weighted out. A round body (a cup, a standing bottle) has no visible heading either, and
//!   its cells only teach the head to answer 0 there;
//! - the offset from the cell's centre to the projection of the object's centre, in cells,
//!   clamped to [`MAX_OFFSET_CELLS`] (every cell of a block points at its middle, as in
//!   CenterNet, also where the block is partly hidden or outside the view).
//!
//! Each cell's weight is the fraction of its pixels showing that object.

use candle_core::{D, DType, Device, Result, Tensor};
use nalgebra::{Isometry3, Vector3};

use crate::observation::CameraView;

/// Regressed values per cell: `cos 4φ`, `sin 4φ`, offset x, offset y (cells).
pub const GEOMETRY_TARGETS: usize = 4;
/// Label fields per cell: the [`GEOMETRY_TARGETS`], then the heading's and the offset's weight.
pub const GEOMETRY_FIELDS: usize = GEOMETRY_TARGETS + 2;
/// Weight of the geometry loss beside the class cross-entropy.
pub const GEOMETRY_WEIGHT: f64 = 1.0;
/// Offsets further than this many cells are clamped (a block spans one or two cells).
pub const MAX_OFFSET_CELLS: f32 = 3.0;
/// A pixel that shows no task object.
pub const NO_OBJECT: u16 = u16::MAX;

/// Where a task object is in a view, from its pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectInImage {
    /// The projection of its centre, in pixels (pixel centres at integer coordinates, as in
    /// [`crate::observation::CameraView`]); it may lie outside the image.
    pub centre: [f64; 2],
    /// The image heading (radians, image x to the right, y down) of its x axis at its centre;
    /// `None` when the body is not upright (its z axis more than about 8° off vertical).
    pub heading: Option<f64>,
}

/// The body at `t_base_obj` as the pinhole camera `view` sees it; `None` when its centre is
/// not in front of the camera.
pub fn object_in_image(view: &CameraView, t_base_obj: &Isometry3<f64>) -> Option<ObjectInImage> {
    let cam_obj = view.t_base_cam.inverse() * t_base_obj;
    let p = cam_obj.translation.vector;
    if p.z <= 1e-6 {
        return None;
    }
    let centre = [view.fx * p.x / p.z + view.cx, view.fy * p.y / p.z + view.cy];
    let upright = (t_base_obj.rotation * Vector3::z()).z.abs() >= 0.99;
    let u = cam_obj.rotation * Vector3::x();
    // The derivative of the projection (fx·x/z, fy·y/z) along u at p.
    let dx = view.fx * (u.x * p.z - p.x * u.z);
    let dy = view.fy * (u.y * p.z - p.y * u.z);
    let heading = (upright && dx.hypot(dy) > 1e-9).then(|| dy.atan2(dx));
    Some(ObjectInImage { centre, heading })
}

/// The geometry labels of a `grid × grid` cell grid over a `width × height` view: `objects`
/// is each pixel's task-object index ([`NO_OBJECT`] elsewhere), row-major; `seen[i]` is
/// object `i` in this view ([`object_in_image`]). Returns `grid²` rows of [`GEOMETRY_FIELDS`]
/// (cells with the geometry of [`super::cell_fractions`]; a cell's centre is the mean of its
/// pixels' centres); `None` when the sizes disagree or an object index has no entry. A cell
/// whose object has no entry in front of the camera gets weight 0.
pub fn cell_geometry(
    objects: &[u16],
    seen: &[Option<ObjectInImage>],
    width: usize,
    height: usize,
    grid: usize,
) -> Option<Vec<f32>> {
    if objects.len() != width * height || grid == 0 || width < grid || height < grid {
        return None;
    }
    let n = seen.len();
    let cells = grid * grid;
    let mut counts = vec![0u32; cells * n];
    let mut totals = vec![0u32; cells];
    for y in 0..height {
        let row = y * grid / height;
        for x in 0..width {
            let cell = row * grid + x * grid / width;
            totals[cell] += 1;
            let o = objects[y * width + x];
            if o == NO_OBJECT {
                continue;
            }
            if o as usize >= n {
                return None;
            }
            counts[cell * n + o as usize] += 1;
        }
    }
    let mut out = vec![0f32; cells * GEOMETRY_FIELDS];
    for cell in 0..cells {
        let here = &counts[cell * n..(cell + 1) * n];
        let Some((o, &count)) = here.iter().enumerate().max_by_key(|(i, c)| (**c, n - i)) else {
            continue;
        };
        let Some(object) = seen[o].filter(|_| count > 0) else {
            continue;
        };
        let weight = count as f32 / totals[cell] as f32;
        let (row, col) = (cell / grid, cell % grid);
        // Pixels `[c·W/G, (c+1)·W/G)` have their centres at integer coordinates.
        let offset = |centre: f64, c: usize, size: usize| {
            let (lo, hi) = (c * size / grid, (c + 1) * size / grid);
            let cell_size = (hi - lo) as f64;
            let mid = (lo + hi) as f64 / 2.0 - 0.5;
            (((centre - mid) / cell_size) as f32).clamp(-MAX_OFFSET_CELLS, MAX_OFFSET_CELLS)
        };
        let f = &mut out[cell * GEOMETRY_FIELDS..(cell + 1) * GEOMETRY_FIELDS];
        f[2] = offset(object.centre[0], col, width);
        f[3] = offset(object.centre[1], row, height);
        f[5] = weight;
        if let Some(phi) = object.heading {
            f[0] = (4.0 * phi).cos() as f32;
            f[1] = (4.0 * phi).sin() as f32;
            f[4] = weight;
        }
    }
    Some(out)
}

/// Weighted squared error of `predicted` `(P, GEOMETRY_TARGETS)` against `labels`
/// `(P, GEOMETRY_FIELDS)`: heading and offset errors each weighted by their cell weight,
/// normalised by the sum of the weights (0 when no cell shows an object).
pub fn geometry_loss(predicted: &Tensor, labels: &Tensor) -> Result<Tensor> {
    let (loss, _) = weighted_geometry_loss(predicted, labels)?;
    Ok(loss)
}

/// [`geometry_loss`] and the sum of the weights it was normalised by.
fn weighted_geometry_loss(predicted: &Tensor, labels: &Tensor) -> Result<(Tensor, f64)> {
    let (targets, w_heading, w_offset) = split(labels)?;
    let sq = (predicted - targets)?.sqr()?;
    let heading = (sq.narrow(1, 0, 2)?.sum(D::Minus1)? * &w_heading)?;
    let offset = (sq.narrow(1, 2, 2)?.sum(D::Minus1)? * &w_offset)?;
    let total = (w_heading.sum_all()? + w_offset.sum_all()?)?.to_scalar::<f32>()? as f64;
    Ok((((heading + offset)?.sum_all()? / total.max(1e-6))?, total))
}

/// The mean of [`geometry_loss`] over the views `(predicted, labels)` in which a task object
/// is seen (0 when none is): every view counts alike, however many cells its objects fill.
/// Pooling the cells instead lets the wrist view, where a block near the fingers fills a
/// dozen cells, outweigh the front view, where it fills one or two.
pub fn views_geometry_loss(views: &[(Tensor, Tensor)], device: &Device) -> Result<Tensor> {
    let mut losses = Vec::with_capacity(views.len());
    for (predicted, labels) in views {
        let (loss, weight) = weighted_geometry_loss(predicted, labels)?;
        if weight > 0.0 {
            losses.push(loss);
        }
    }
    match losses.len() {
        0 => Tensor::zeros((), DType::F32, device),
        n => Tensor::stack(&losses, 0)?.sum_all()? / n as f64,
    }
}

/// Weighted sums of the geometry head's errors over some cells, to be averaged.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GeometryErrors {
    /// Σ weight · |heading error| in degrees, modulo a quarter turn (0–45°).
    pub heading_deg: f64,
    /// Σ heading weight.
    pub heading_weight: f64,
    /// Σ weight · |offset error| in cells.
    pub offset_cells: f64,
    /// Σ offset weight.
    pub offset_weight: f64,
}

impl GeometryErrors {
    /// The errors of `predicted` against `labels` (shapes as in [`geometry_loss`]).
    pub fn measure(predicted: &Tensor, labels: &Tensor) -> Result<Self> {
        let p = predicted.to_vec2::<f32>()?;
        let l = labels.to_vec2::<f32>()?;
        let mut e = Self::default();
        for (p, l) in p.iter().zip(&l) {
            let (wh, wo) = (l[4] as f64, l[5] as f64);
            if wh > 0.0 {
                let d = (p[1] as f64).atan2(p[0] as f64) - (l[1] as f64).atan2(l[0] as f64);
                let d = d.sin().atan2(d.cos()).abs() / 4.0;
                e.heading_deg += wh * d.to_degrees();
                e.heading_weight += wh;
            }
            if wo > 0.0 {
                let d = ((p[2] - l[2]) as f64).hypot((p[3] - l[3]) as f64);
                e.offset_cells += wo * d;
                e.offset_weight += wo;
            }
        }
        Ok(e)
    }

    /// Both sums together.
    pub fn add(&mut self, other: &Self) {
        self.heading_deg += other.heading_deg;
        self.heading_weight += other.heading_weight;
        self.offset_cells += other.offset_cells;
        self.offset_weight += other.offset_weight;
    }

    /// Mean heading error in degrees, if any cell had a heading.
    pub fn mean_heading_deg(&self) -> Option<f64> {
        (self.heading_weight > 0.0).then(|| self.heading_deg / self.heading_weight)
    }

    /// Mean offset error in cells, if any cell showed an object.
    pub fn mean_offset_cells(&self) -> Option<f64> {
        (self.offset_weight > 0.0).then(|| self.offset_cells / self.offset_weight)
    }
}

/// Targets `(P, 4)`, heading weights `(P)` and offset weights `(P)` of labels `(P, 6)`.
fn split(labels: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
    Ok((
        labels.narrow(1, 0, GEOMETRY_TARGETS)?,
        labels.narrow(1, 4, 1)?.squeeze(1)?,
        labels.narrow(1, 5, 1)?.squeeze(1)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use std::f64::consts::FRAC_PI_2;

    /// A 640×480 camera 1 m above the origin looking straight down: image x along base x,
    /// image y along base −y.
    fn top_down() -> CameraView {
        let r = nalgebra::Rotation3::from_basis_unchecked(&[
            Vector3::x(),
            -Vector3::y(),
            -Vector3::z(),
        ]);
        CameraView {
            name: "top".into(),
            width: 640,
            height: 480,
            rgb: Vec::new(),
            depth_m: Vec::new(),
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
            t_base_cam: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 1.0),
                UnitQuaternion::from_rotation_matrix(&r),
            ),
        }
    }

    #[test]
    fn an_upright_body_turned_by_yaw_has_that_heading_in_a_top_down_view() {
        let cam = top_down();
        for yaw in [0.0, 0.3, -0.6, 1.2] {
            let obj = Isometry3::from_parts(
                Translation3::new(0.05, -0.02, 0.2),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            );
            let seen = object_in_image(&cam, &obj).unwrap();
            // Base y is image −y, so a yaw turns the image heading the other way.
            assert!((seen.heading.unwrap() + yaw).abs() < 1e-9, "{yaw} {seen:?}");
            // 0.8 m below the camera: 0.05 m is 31.25 px right, 0.02 m 12.5 px down.
            assert!((seen.centre[0] - 350.75).abs() < 1e-9, "{seen:?}");
            assert!((seen.centre[1] - 252.0).abs() < 1e-9, "{seen:?}");
        }
        let lying = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.02),
            UnitQuaternion::from_euler_angles(0.0, FRAC_PI_2, 0.0),
        );
        assert_eq!(object_in_image(&cam, &lying).unwrap().heading, None);
        let above = Isometry3::translation(0.0, 0.0, 1.5);
        assert_eq!(object_in_image(&cam, &above), None);
    }

    #[test]
    fn every_cell_of_an_object_points_at_its_centre_with_its_heading() {
        // 8×8 view, 4×4 grid (2×2-pixel cells, centred at 0.5, 2.5, …); object 0 covers
        // pixels x 2..6, y 2..4 and its centre projects to (3.5, 2.5).
        let (w, h, g) = (8, 8, 4);
        let mut objects = vec![NO_OBJECT; w * h];
        for y in 2..4 {
            for x in 2..6 {
                objects[y * w + x] = 0;
            }
        }
        let block = ObjectInImage {
            centre: [3.5, 2.5],
            heading: Some(0.1),
        };
        let f = cell_geometry(&objects, &[Some(block)], w, h, g).unwrap();
        let cell = |r: usize, c: usize| &f[(r * g + c) * GEOMETRY_FIELDS..][..GEOMETRY_FIELDS];
        assert_eq!(&cell(1, 1)[2..], &[0.5, 0.0, 1.0, 1.0]);
        assert_eq!(&cell(1, 2)[2..], &[-0.5, 0.0, 1.0, 1.0]);
        assert!((cell(1, 1)[0] - 0.4f32.cos()).abs() < 1e-6);
        assert!((cell(1, 1)[1] - 0.4f32.sin()).abs() < 1e-6);
        assert_eq!(cell(0, 0), &[0.0; GEOMETRY_FIELDS]);
        // Without a heading, only the offset is weighted; far centres are clamped.
        let far = ObjectInImage {
            centre: [100.0, 2.5],
            heading: None,
        };
        let f = cell_geometry(&objects, &[Some(far)], w, h, g).unwrap();
        assert_eq!(
            &f[(g + 1) * GEOMETRY_FIELDS..][..GEOMETRY_FIELDS],
            &[0.0, 0.0, MAX_OFFSET_CELLS, 0.0, 0.0, 1.0]
        );
        // An object behind the camera teaches nothing.
        let f = cell_geometry(&objects, &[None], w, h, g).unwrap();
        assert!(f.iter().all(|&v| v == 0.0));
        assert!(cell_geometry(&objects, &[], w, h, g).is_none());
        assert!(cell_geometry(&objects, &[None], w, h - 1, g).is_none());
    }

    #[test]
    fn the_loss_and_errors_vanish_at_the_labels_and_grow_with_the_error() -> Result<()> {
        let dev = Device::Cpu;
        let phi = 0.2f32;
        // One cell showing an object, one showing none.
        let mut l = vec![0f32; 2 * GEOMETRY_FIELDS];
        l[..GEOMETRY_FIELDS].copy_from_slice(&[
            (4.0 * phi).cos(),
            (4.0 * phi).sin(),
            0.5,
            -0.25,
            1.0,
            1.0,
        ]);
        let labels = Tensor::from_vec(l, (2, GEOMETRY_FIELDS), &dev)?;
        let exact = labels.narrow(1, 0, GEOMETRY_TARGETS)?;
        assert!(geometry_loss(&exact, &labels)?.to_scalar::<f32>()? < 1e-12);
        let e = GeometryErrors::measure(&exact, &labels)?;
        assert!(e.mean_heading_deg().unwrap() < 1e-4);
        assert!(e.mean_offset_cells().unwrap() < 1e-6);
        // 10° off in heading (40° in the 4φ circle) and 0.5 cells off in offset; the empty
        // cell's prediction does not count.
        let off = 4.0 * (phi + 10f32.to_radians());
        let wrong = Tensor::from_slice(
            &[off.cos(), off.sin(), 1.0, -0.25, 9.0, 9.0, 9.0, 9.0],
            (2, GEOMETRY_TARGETS),
            &dev,
        )?;
        let e = GeometryErrors::measure(&wrong, &labels)?;
        assert!((e.mean_heading_deg().unwrap() - 10.0).abs() < 1e-3, "{e:?}");
        assert!((e.mean_offset_cells().unwrap() - 0.5).abs() < 1e-6);
        let chord = 2.0 * (1.0 - 40f32.to_radians().cos());
        let l = geometry_loss(&wrong, &labels)?.to_scalar::<f32>()?;
        assert!((l - (chord + 0.25) / 2.0).abs() < 1e-5, "{l}");
        Ok(())
    }

    #[test]
    fn every_view_that_shows_an_object_counts_alike() -> Result<()> {
        let dev = Device::Cpu;
        // A view with one object cell 1 cell off, one with four cells exact, one with none.
        let view = |cells: usize, off: f32| -> Result<(Tensor, Tensor)> {
            let mut l = vec![0f32; 4 * GEOMETRY_FIELDS];
            let mut p = vec![0f32; 4 * GEOMETRY_TARGETS];
            for c in 0..cells {
                l[c * GEOMETRY_FIELDS..][..GEOMETRY_FIELDS]
                    .copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
                p[c * GEOMETRY_TARGETS..][..GEOMETRY_TARGETS]
                    .copy_from_slice(&[1.0, 0.0, off, 0.0]);
            }
            Ok((
                Tensor::from_vec(p, (4, GEOMETRY_TARGETS), &dev)?,
                Tensor::from_vec(l, (4, GEOMETRY_FIELDS), &dev)?,
            ))
        };
        let (small, big, empty) = (view(1, 1.0)?, view(4, 0.0)?, view(0, 5.0)?);
        // The small view's loss is 1 / 2 (offset error 1, weights 1 + 1); pooled with the big
        // view's four exact cells it would be 1 / 10.
        let l = views_geometry_loss(&[small.clone(), big, empty.clone()], &dev)?;
        assert!((l.to_scalar::<f32>()? - 0.25).abs() < 1e-6);
        let l = views_geometry_loss(&[small], &dev)?;
        assert!((l.to_scalar::<f32>()? - 0.5).abs() < 1e-6);
        let l = views_geometry_loss(&[empty], &dev)?;
        assert_eq!(l.to_scalar::<f32>()?, 0.0);
        Ok(())
    }
}
