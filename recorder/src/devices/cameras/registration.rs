//! Registration of a depth image to its colour camera: every valid depth pixel is lifted with
//! the depth camera's intrinsics, moved into the colour camera by `T_color_depth` and
//! projected there. Each depth pixel covers the colour pixels inside its projected footprint
//! (its four corners, shared with its neighbours on the same surface), so a surface keeps no
//! gaps when the colour camera sees it larger or from another angle; where several depth pixels land on one colour pixel the nearest wins (a z-buffer),
//! so a background never shows through a foreground object. Colour pixels no depth pixel
//! covers — the part of the scene only the colour camera sees — stay invalid.

use nalgebra::{Isometry3, Vector3};

use crate::station::frame::DEPTH_INVALID;
use crate::station::pinhole::CameraIntrinsics;

/// The fixed geometry between a depth camera and the colour camera it is registered to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthRegistration {
    /// The depth sensor's intrinsics (its own image size).
    pub depth: CameraIntrinsics,
    /// The colour camera's intrinsics: the registered image's size.
    pub color: CameraIntrinsics,
    /// Pose of the depth camera in the colour camera's optical frame.
    pub t_color_depth: Isometry3<f64>,
}

impl DepthRegistration {
    /// The depth image `depth_mm` (the depth camera's size, millimetres of z in the depth
    /// frame, [`DEPTH_INVALID`] for none) as seen by the colour camera: millimetres of z in
    /// the colour frame, one per colour pixel, [`DEPTH_INVALID`] where nothing was seen.
    pub fn register(&self, depth_mm: &[u16]) -> Result<Vec<u16>, String> {
        let (dw, dh) = (self.depth.width as usize, self.depth.height as usize);
        if depth_mm.len() != dw * dh {
            return Err(format!(
                "depth image has {} pixels; the depth camera is {dw}×{dh}",
                depth_mm.len()
            ));
        }
        let (cw, ch) = (self.color.width as i64, self.color.height as i64);
        let mut out = vec![u16::MAX; self.color.pixel_count()];
        let (k, c) = (&self.depth, &self.color);
        let rot = self.t_color_depth.rotation;
        let t = self.t_color_depth.translation.vector;
        // Corner (cu, cv) of the depth grid sits at (cu − ½, cv − ½) and touches pixels
        // cu − 1 … cu, cv − 1 … cv. A pixel's corner lies at the mean depth of the pixels
        // sharing it that are on the same surface (within 2 %, at least 2 mm, of the pixel's
        // own depth), so neighbours on a surface share their corners exactly and it tiles the
        // colour image without seams.
        let tol = |d: u16| (d / 50).max(2);
        // The (up to four) valid pixels touching corner (cu, cv).
        let neighbours = |cu: usize, cv: usize| {
            let mut near = [DEPTH_INVALID; 4];
            for (row, y) in [(0, cv.wrapping_sub(1)), (2, cv)] {
                if y < dh {
                    let line = &depth_mm[y * dw..(y + 1) * dw];
                    if cu >= 1 {
                        near[row] = line[cu - 1];
                    }
                    if cu < dw {
                        near[row + 1] = line[cu];
                    }
                }
            }
            near.into_iter().filter(|&e| e != DEPTH_INVALID)
        };
        // Metres from a sum of millimetres over a count of 1 … 4.
        const MEAN_M: [f64; 5] = [0.0, 1e-3, 1e-3 / 2.0, 1e-3 / 3.0, 1e-3 / 4.0];
        // A corner at depth z (m) in the colour image: (x, y, z in the colour frame).
        // The corner's ray R·((cu − ½ − cx)/fx, (cv − ½ − cy)/fy, 1), as a column part plus
        // a row part computed once per frame.
        let r = rot.to_rotation_matrix();
        let col_ray: Vec<Vector3<f64>> = (0..=dw)
            .map(|cu| r * Vector3::new((cu as f64 - 0.5 - k.cx) / k.fx, 0.0, 0.0))
            .collect();
        let row_ray: Vec<Vector3<f64>> = (0..=dh)
            .map(|cv| r * Vector3::new(0.0, (cv as f64 - 0.5 - k.cy) / k.fy, 1.0))
            .collect();
        let place = |cu: usize, cv: usize, z: f64| {
            let ray = col_ray[cu] + row_ray[cv];
            let p = t + ray * z;
            let inv_z = 1.0 / p.z;
            (p.z > 1e-9).then(|| [c.fx * p.x * inv_z + c.cx, c.fy * p.y * inv_z + c.cy, p.z])
        };
        // Corners whose pixels all lie on one surface (the common case) are placed once per
        // frame; every pixel touching them would compute the same point. `None`: mixed or
        // behind the colour camera, placed per pixel below. Two rows of corners are kept, the
        // top and bottom edges of the pixel row at hand, so they stay in cache.
        let shared = |cu: usize, cv: usize| {
            let (mut lo, mut hi, mut sum, mut n) = (u16::MAX, 0u16, 0u32, 0usize);
            for e in neighbours(cu, cv) {
                (lo, hi, sum, n) = (lo.min(e), hi.max(e), sum + u32::from(e), n + 1);
            }
            (n > 0 && hi - lo <= tol(lo))
                .then(|| place(cu, cv, f64::from(sum) * MEAN_M[n]))
                .flatten()
        };
        let corner_row = |cv: usize, row: &mut Vec<Option<[f64; 3]>>| {
            row.clear();
            row.extend((0..=dw).map(|cu| shared(cu, cv)));
        };
        let (mut top, mut bottom) = (Vec::with_capacity(dw + 1), Vec::with_capacity(dw + 1));
        corner_row(0, &mut top);
        for v in 0..dh {
            corner_row(v + 1, &mut bottom);
            for u in 0..dw {
                let d = depth_mm[v * dw + u];
                if d == DEPTH_INVALID {
                    continue;
                }
                let mut lo = [f64::INFINITY; 2];
                let mut hi = [f64::NEG_INFINITY; 2];
                let mut z_color = 0.0;
                let mut behind = false;
                for (a, b) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (cu, cv) = (u + a, v + b);
                    let row = if b == 0 { &top } else { &bottom };
                    let q = row[cu].or_else(|| {
                        let (mut sum, mut n) = (0u32, 0usize);
                        for e in neighbours(cu, cv).filter(|e| e.abs_diff(d) <= tol(d)) {
                            (sum, n) = (sum + u32::from(e), n + 1);
                        }
                        place(cu, cv, f64::from(sum) * MEAN_M[n])
                    });
                    let Some([x, y, z]) = q else {
                        behind = true;
                        continue;
                    };
                    lo = [lo[0].min(x), lo[1].min(y)];
                    hi = [hi[0].max(x), hi[1].max(y)];
                    z_color += z * 0.25;
                }
                if behind {
                    continue;
                }
                // Rounded to the millimetre (z is positive here, so half up is `round`).
                let mm = (z_color * 1000.0 + 0.5) as i64;
                if !(1..i64::from(u16::MAX)).contains(&mm) {
                    continue;
                }
                let mm = mm as u16;
                // Colour pixels whose centres (integer coordinates) lie in the footprint [lo, hi),
                // widened by a millionth of a pixel so that neighbouring footprints, which
                // share edges up to rounding, leave no gap between them.
                const SEAM: f64 = 1e-6;
                let (u0, u1) = (ceil(lo[0] - SEAM), ceil(hi[0] + SEAM));
                let (v0, v1) = (ceil(lo[1] - SEAM), ceil(hi[1] + SEAM));
                for cv in v0.max(0)..v1.min(ch) {
                    let row = cv as usize * cw as usize;
                    for cu in u0.max(0)..u1.min(cw) {
                        let px = &mut out[row + cu as usize];
                        *px = (*px).min(mm);
                    }
                }
            }
            std::mem::swap(&mut top, &mut bottom);
        }
        for px in &mut out {
            if *px == u16::MAX {
                *px = DEPTH_INVALID;
            }
        }
        Ok(out)
    }
}

/// `x.ceil() as i64` without the libm call the x86-64 baseline makes for `ceil` (no SSE4.1),
/// for |x| far below 2⁶³ (pixel coordinates).
fn ceil(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) < x { i + 1 } else { i }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    const PLANE_Z: f64 = 1.0;
    const BOX_MIN: [f64; 3] = [-0.10, -0.08, 0.60];
    const BOX_MAX: [f64; 3] = [0.06, 0.10, 0.70];

    fn intrinsics(width: u32, height: u32, f: f64) -> CameraIntrinsics {
        CameraIntrinsics::centred(width, height, f, 0.1, 4.0)
    }

    /// What each pixel of a view saw: z (m) and whether it was the box; `None`: nothing.
    type View = Vec<Option<(f64, bool)>>;

    /// The scene in the colour frame: a wall at z = 1 m and a box in front of it. The ray
    /// parameter of the first hit of `origin + t·dir`.
    fn cast(origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<(f64, bool)> {
        let mut best: Option<(f64, bool)> = None;
        if dir.z.abs() > 1e-12 {
            let t = (PLANE_Z - origin.z) / dir.z;
            if t > 0.0 {
                best = Some((t, false));
            }
        }
        // Slab test against the box.
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            if dir[a].abs() < 1e-12 {
                if origin[a] < BOX_MIN[a] || origin[a] > BOX_MAX[a] {
                    return best;
                }
                continue;
            }
            let (ta, tb) = (
                (BOX_MIN[a] - origin[a]) / dir[a],
                (BOX_MAX[a] - origin[a]) / dir[a],
            );
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        if t0 <= t1 && best.is_none_or(|(t, _)| t0 < t) {
            best = Some((t0, true));
        }
        best
    }

    /// What `k` at pose `t_color_cam` sees: z (m) in its own frame per pixel, and whether
    /// the box was hit.
    fn render(k: &CameraIntrinsics, t_color_cam: &Isometry3<f64>) -> View {
        let origin = Point3::from(t_color_cam.translation.vector);
        let mut out = Vec::with_capacity(k.pixel_count());
        for v in 0..k.height {
            for u in 0..k.width {
                let ray = k.unproject(u as f64, v as f64, 1.0).coords;
                let dir = t_color_cam.rotation * ray;
                out.push(cast(&origin, &dir));
            }
        }
        out
    }

    /// The registration under test, the depth image and what each depth pixel saw.
    fn setup(depth: CameraIntrinsics) -> (DepthRegistration, Vec<u16>, View) {
        let color = intrinsics(640, 480, 600.0);
        // The depth sensor 5 cm to the colour camera's right, turned 1° about y and 0.5°
        // about x (a stereo module beside its RGB sensor).
        let t_color_depth = Isometry3::from_parts(
            Translation3::new(0.05, 0.003, -0.002),
            UnitQuaternion::from_euler_angles(0.5f64.to_radians(), 1f64.to_radians(), 0.0),
        );
        let view = render(&depth, &t_color_depth);
        let depth_mm = view
            .iter()
            .map(|h| h.map_or(DEPTH_INVALID, |(t, _)| (t * 1000.0).round() as u16))
            .collect();
        (
            DepthRegistration {
                depth,
                color,
                t_color_depth,
            },
            depth_mm,
            view,
        )
    }

    /// Checks `registered` against the colour camera's own view: every pixel the depth camera
    /// also sees (not in the box's shadow from the depth sensor, nor within `margin` pixels of
    /// an edge) has its depth within `tol_mm`; pixels only the colour camera sees hold nothing
    /// made up (the box's depth never bleeds onto the wall beside it). Returns the pixels
    /// compared and those both cameras see that were left without depth.
    fn check(
        reg: &DepthRegistration,
        depth_view: &[Option<(f64, bool)>],
        registered: &[u16],
        margin: usize,
        tol_mm: f64,
    ) -> (usize, usize) {
        let color = &reg.color;
        let truth = render(color, &Isometry3::identity());
        let depth_origin = Point3::from(reg.t_color_depth.translation.vector);
        let (w, h) = (color.width as usize, color.height as usize);
        let (mut compared, mut holes) = (0, 0);
        for v in margin..h - margin {
            for u in margin..w - margin {
                let i = v * w + u;
                let Some((z, on_box)) = truth[i] else {
                    continue;
                };
                let near_edge = (v - margin..=v + margin)
                    .flat_map(|vv| (u - margin..=u + margin).map(move |uu| vv * w + uu))
                    .any(|j| truth[j].map(|t| t.1) != Some(on_box));
                if near_edge {
                    continue;
                }
                let p = color.unproject(u as f64, v as f64, z);
                // Visible from the depth sensor: its ray to p hits p first.
                let to = p - depth_origin;
                // Inside the depth image, away from the depth sensor's own silhouette edges
                // (where its pixel saw the other surface).
                let (dw, dh) = (reg.depth.width as i64, reg.depth.height as i64);
                let m = margin as i64;
                let same_in_depth = reg
                    .depth
                    .project(&reg.t_color_depth.inverse_transform_point(&p))
                    .is_some_and(|q| {
                        let (qu, qv) = (q.x.round() as i64, q.y.round() as i64);
                        (qv - m..=qv + m).all(|y| {
                            (qu - m..=qu + m).all(|x| {
                                (0..dw).contains(&x)
                                    && (0..dh).contains(&y)
                                    && depth_view[(y * dw + x) as usize].map(|t| t.1)
                                        == Some(on_box)
                            })
                        })
                    });
                let seen = same_in_depth
                    && cast(&depth_origin, &to.normalize())
                        .is_some_and(|(t, _)| (t - to.norm()).abs() < 1e-6);
                let got = registered[i];
                if !seen {
                    assert!(
                        got == DEPTH_INVALID || (f64::from(got) - z * 1000.0).abs() <= tol_mm,
                        "({u}, {v}) hidden from the depth sensor got {got} mm (wall {z:.4} m)"
                    );
                    continue;
                }
                if got == DEPTH_INVALID {
                    holes += 1;
                    continue;
                }
                let err_mm = (f64::from(got) - z * 1000.0).abs();
                assert!(
                    err_mm <= tol_mm,
                    "({u}, {v}) {} registered {got} mm, true {:.1} mm",
                    if on_box { "box" } else { "wall" },
                    z * 1000.0
                );
                compared += 1;
            }
        }
        (compared, holes)
    }

    #[test]
    fn a_wall_and_a_box_register_to_the_colour_view_within_a_millimetre() {
        let (reg, depth_mm, view) = setup(intrinsics(640, 480, 600.0));
        let registered = reg.register(&depth_mm).unwrap();
        let (compared, holes) = check(&reg, &view, &registered, 1, 1.0);
        assert!(compared > 250_000, "{compared} pixels compared");
        assert_eq!(holes, 0, "pixels both cameras see left without depth");
        // The box's shadow from the depth sensor (the wall strip beside it) is left invalid.
        let invalid = registered.iter().filter(|&&d| d == DEPTH_INVALID).count();
        assert!(invalid > 1000, "{invalid} invalid pixels: no shadow?");
    }

    #[test]
    fn a_lower_resolution_depth_camera_still_leaves_no_holes() {
        // 424×240 depth (a D4xx mode) registered to 640×480 colour: each depth pixel covers
        // several colour pixels.
        let mut depth = intrinsics(424, 240, 300.0);
        depth.cx = 211.5;
        let (reg, depth_mm, view) = setup(depth);
        let registered = reg.register(&depth_mm).unwrap();
        let (compared, holes) = check(&reg, &view, &registered, 2, 3.0);
        assert!(compared > 200_000, "{compared}");
        assert_eq!(holes, 0);
    }

    #[test]
    fn a_depth_image_registered_to_its_own_camera_comes_back_unchanged() {
        let k = intrinsics(640, 480, 600.0);
        let depth_mm: Vec<u16> = render(&k, &Isometry3::identity())
            .iter()
            .map(|h| h.map_or(DEPTH_INVALID, |(t, _)| (t * 1000.0).round() as u16))
            .collect();
        let reg = DepthRegistration {
            depth: k,
            color: k,
            t_color_depth: Isometry3::identity(),
        };
        let registered = reg.register(&depth_mm).unwrap();
        let differ = (0..depth_mm.len())
            .filter(|&i| registered[i] != depth_mm[i])
            .count();
        assert_eq!(differ, 0, "pixels moved or changed");
    }

    #[test]
    fn ceil_matches_the_standard_one() {
        for x in [
            -2.5, -1.0, -0.999_999, -1e-9, 0.0, 1e-9, 0.5, 1.0, 1.000_001, 639.5,
        ] {
            assert_eq!(ceil(x), x.ceil() as i64, "{x}");
        }
    }

    #[test]
    fn a_depth_image_of_the_wrong_size_is_refused() {
        let (reg, _, _) = setup(intrinsics(640, 480, 600.0));
        let e = reg.register(&[0; 10]).unwrap_err();
        assert!(e.contains("10 pixels") && e.contains("640×480"), "{e}");
    }
}
