//! Clipping camera-frame triangles against the near plane and a guard band around the image
//! (Sutherland–Hodgman), so that triangles crossing the near plane keep their visible part
//! and projected coordinates stay small enough for exact fixed-point edge functions.

use nalgebra::{Point3, Vector3};

/// A half-space `normal · p + offset ≥ 0` in the camera frame.
#[derive(Clone, Copy, Debug)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    /// Signed value at `p` (≥ 0 inside, not normalised).
    #[inline]
    pub fn eval(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.offset
    }
}

/// Clips the convex polygon `poly` against every plane whose bit is set in `mask`, in place;
/// `scratch` is reused working space. Leaves `poly` empty when nothing remains.
pub fn clip_polygon(
    poly: &mut Vec<Point3<f64>>,
    scratch: &mut Vec<Point3<f64>>,
    planes: &[Plane],
    mask: u32,
) {
    for (k, plane) in planes.iter().enumerate() {
        if mask & (1 << k) == 0 {
            continue;
        }
        scratch.clear();
        let n = poly.len();
        for i in 0..n {
            let a = poly[i];
            let b = poly[(i + 1) % n];
            let (fa, fb) = (plane.eval(&a), plane.eval(&b));
            if fa >= 0.0 {
                scratch.push(a);
            }
            if (fa >= 0.0) != (fb >= 0.0) {
                let t = fa / (fa - fb);
                scratch.push(a + (b - a) * t);
            }
        }
        std::mem::swap(poly, scratch);
        if poly.len() < 3 {
            poly.clear();
            return;
        }
    }
}
