//! Pinhole camera model in the optical convention (x right, y down, z forward).
//!
//! Pixel `(u, v)` with integer coordinates is the *centre* of pixel column `u`, row `v`
//! (OpenCV convention). Depth is the z coordinate in the camera frame, not the ray length.

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

/// Intrinsics of one RGB-D camera: focal lengths and principal point in pixels, image size and
/// the metric range in which the depth sensor reports valid values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    /// Nearest valid depth in metres.
    pub depth_min: f64,
    /// Farthest valid depth in metres.
    pub depth_max: f64,
}

impl CameraIntrinsics {
    /// A `width`×`height` camera with focal length `f` (pixels) on both axes and the principal
    /// point at the image centre, valid depth from `depth_min` to `depth_max` metres.
    pub fn centred(width: u32, height: u32, f: f64, depth_min: f64, depth_max: f64) -> Self {
        Self {
            fx: f,
            fy: f,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            width,
            height,
            depth_min,
            depth_max,
        }
    }

    /// Projects a point in the camera frame to pixel coordinates; `None` behind the camera.
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<Point2<f64>> {
        if p_cam.z <= 1e-9 {
            return None;
        }
        Some(Point2::new(
            self.fx * p_cam.x / p_cam.z + self.cx,
            self.fy * p_cam.y / p_cam.z + self.cy,
        ))
    }

    /// Lifts pixel `(u, v)` with depth `z` (metres) into the camera frame.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// The 3×3 matrix K, row-major.
    pub fn k_matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// Whether a depth in metres lies inside the sensor's valid range.
    pub fn depth_valid(&self, z: f64) -> bool {
        z >= self.depth_min && z <= self.depth_max
    }

    /// Number of pixels in one image.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_unproject() {
        let k = CameraIntrinsics {
            fx: 460.0,
            fy: 455.0,
            cx: 319.5,
            cy: 239.5,
            width: 640,
            height: 480,
            depth_min: 0.2,
            depth_max: 3.0,
        };
        let p = k.unproject(100.25, 400.5, 0.73);
        let uv = k.project(&p).unwrap();
        assert!((uv.x - 100.25).abs() < 1e-9 && (uv.y - 400.5).abs() < 1e-9);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }
}
