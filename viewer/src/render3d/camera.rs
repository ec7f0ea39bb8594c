//! Virtual cameras of the 3D view: an orbit camera for the GUI and fixed views for snapshots.
//!
//! World frame: the station's `base` (x forward, y left, z up). Projection matrices map view
//! depth to wgpu's clip range `0..1`; pixel `(x, y)` of an image covers `[x, x+1) × [y, y+1)`
//! with `y` down, so the centre of the top-left pixel is `(0.5, 0.5)`.

use nalgebra::{Matrix4, Point3, Vector3, Vector4};

/// A pinhole camera looking from `eye` at `target`, z up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VirtualCamera {
    /// Camera position in the world frame (m).
    pub eye: Point3<f64>,
    /// Point looked at (m).
    pub target: Point3<f64>,
    /// Vertical field of view (rad).
    pub fov_y: f64,
    /// Near and far clip distances (m).
    pub near: f64,
    pub far: f64,
}

impl VirtualCamera {
    /// World → view (right-handed, camera looks down −z, y up on screen).
    pub fn view(&self) -> Matrix4<f64> {
        let forward = self.target - self.eye;
        // Looking straight down z would make z-up degenerate: fall back to x as up.
        let up = if forward.cross(&Vector3::z()).norm() < 1e-9 * forward.norm().max(1e-12) {
            Vector3::x()
        } else {
            Vector3::z()
        };
        Matrix4::look_at_rh(&self.eye, &self.target, &up)
    }

    /// View → clip for an image `aspect = width / height`, depth mapped to `0..1`.
    pub fn projection(&self, aspect: f64) -> Matrix4<f64> {
        let f = 1.0 / (self.fov_y / 2.0).tan();
        let (n, far) = (self.near, self.far);
        Matrix4::new(
            f / aspect,
            0.0,
            0.0,
            0.0,
            0.0,
            f,
            0.0,
            0.0,
            0.0,
            0.0,
            far / (n - far),
            n * far / (n - far),
            0.0,
            0.0,
            -1.0,
            0.0,
        )
    }

    /// World → clip for an image of `width × height` pixels.
    pub fn view_proj(&self, width: u32, height: u32) -> Matrix4<f64> {
        self.projection(width as f64 / height.max(1) as f64) * self.view()
    }

    /// Where a world point lands in a `width × height` image (pixel coordinates as in the
    /// module docs); `None` behind the camera or outside the clip depth range.
    pub fn project(&self, p_world: &Point3<f64>, width: u32, height: u32) -> Option<[f64; 2]> {
        let clip =
            self.view_proj(width, height) * Vector4::new(p_world.x, p_world.y, p_world.z, 1.0);
        if clip.w <= 1e-9 || clip.z < 0.0 || clip.z > clip.w {
            return None;
        }
        let (x, y) = (clip.x / clip.w, clip.y / clip.w);
        Some([
            (x + 1.0) / 2.0 * width as f64,
            (1.0 - y) / 2.0 * height as f64,
        ])
    }
}

/// The GUI's camera: orbits around `target` at `distance`, `yaw` about z from +x, `pitch`
/// above the xy plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    pub target: Point3<f64>,
    /// Radians about z, 0 looks from +x towards −x.
    pub yaw: f64,
    /// Radians above the horizontal, clamped to ±85°.
    pub pitch: f64,
    /// Metres from the target.
    pub distance: f64,
    /// Vertical field of view (rad).
    pub fov_y: f64,
    home: (Point3<f64>, f64, f64, f64),
}

/// Radians of orbit per pixel of drag.
const ORBIT_PER_PIXEL: f64 = 0.008;
const MAX_PITCH: f64 = 85.0 * std::f64::consts::PI / 180.0;

impl OrbitCamera {
    /// A camera whose home (what [`OrbitCamera::reset`] returns to) is the given pose.
    pub fn new(target: Point3<f64>, yaw: f64, pitch: f64, distance: f64) -> Self {
        let pitch = pitch.clamp(-MAX_PITCH, MAX_PITCH);
        Self {
            target,
            yaw,
            pitch,
            distance,
            fov_y: 50f64.to_radians(),
            home: (target, yaw, pitch, distance),
        }
    }

    /// The station seen from behind the arm, over its left shoulder: target over the workspace.
    pub fn station_default() -> Self {
        Self::new(Point3::new(0.3, 0.0, 0.1), 2.4, 0.55, 1.5)
    }

    /// Rotates by a mouse drag of `(dx, dy)` pixels.
    pub fn orbit(&mut self, dx: f64, dy: f64) {
        self.yaw -= dx * ORBIT_PER_PIXEL;
        self.pitch = (self.pitch + dy * ORBIT_PER_PIXEL).clamp(-MAX_PITCH, MAX_PITCH);
    }

    /// Moves the target by a drag of `(dx, dy)` pixels in a view `height` pixels tall, so the
    /// point under the cursor follows it at the target's depth.
    pub fn pan(&mut self, dx: f64, dy: f64, height: f64) {
        let cam = self.camera();
        let forward = (cam.target - cam.eye).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let up = right.cross(&forward);
        let metres_per_pixel = 2.0 * self.distance * (self.fov_y / 2.0).tan() / height.max(1.0);
        self.target += (-dx * right + dy * up) * metres_per_pixel;
    }

    /// Zooms by `steps` (positive = closer), 10 % per step, between 5 cm and 50 m.
    pub fn zoom(&mut self, steps: f64) {
        self.distance = (self.distance * (-0.1 * steps).exp()).clamp(0.05, 50.0);
    }

    /// Back to the pose it was created with.
    pub fn reset(&mut self) {
        (self.target, self.yaw, self.pitch, self.distance) = self.home;
    }

    /// The virtual camera of the current pose.
    pub fn camera(&self) -> VirtualCamera {
        let dir = Vector3::new(
            self.pitch.cos() * self.yaw.cos(),
            self.pitch.cos() * self.yaw.sin(),
            self.pitch.sin(),
        );
        VirtualCamera {
            eye: self.target + dir * self.distance,
            target: self.target,
            fov_y: self.fov_y,
            near: (self.distance * 0.01).max(0.005),
            far: self.distance * 20.0 + 10.0,
        }
    }
}

/// The fixed cameras of headless snapshots: `(name, camera)`, looking at the workspace from
/// behind the arm (the GUI's home view), from its right side and from above.
pub fn snapshot_cameras() -> Vec<(&'static str, VirtualCamera)> {
    let target = Point3::new(0.3, 0.0, 0.1);
    let at = |eye: [f64; 3]| VirtualCamera {
        eye: Point3::from(eye),
        target,
        fov_y: 50f64.to_radians(),
        near: 0.02,
        far: 20.0,
    };
    vec![
        ("perspective", OrbitCamera::station_default().camera()),
        ("side", at([0.3, -1.6, 0.35])),
        ("top", at([0.3, 0.0, 1.7])),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_projects_to_the_image_centre() {
        let cam = OrbitCamera::station_default().camera();
        let [x, y] = cam.project(&cam.target, 640, 480).unwrap();
        assert!(
            (x - 320.0).abs() < 1e-9 && (y - 240.0).abs() < 1e-9,
            "{x} {y}"
        );
        // Straight down: the degenerate-up fallback still projects.
        let top = VirtualCamera {
            eye: Point3::new(0.0, 0.0, 2.0),
            target: Point3::origin(),
            ..cam
        };
        assert!(top.project(&Point3::new(0.1, 0.0, 0.0), 100, 100).is_some());
    }

    #[test]
    fn z_up_is_up_on_screen_and_behind_is_none() {
        let cam = OrbitCamera::station_default().camera();
        let above = cam.target + Vector3::new(0.0, 0.0, 0.1);
        let [_, y] = cam.project(&above, 640, 480).unwrap();
        assert!(y < 240.0);
        let behind = cam.eye + (cam.eye - cam.target);
        assert!(cam.project(&behind, 640, 480).is_none());
    }

    #[test]
    fn orbit_pan_zoom_and_reset() {
        let mut c = OrbitCamera::station_default();
        let home = c;
        c.orbit(50.0, -20.0);
        c.zoom(3.0);
        assert!(c.distance < home.distance);
        // Panning by a drag moves the old target the same number of pixels on screen.
        let before = c.camera();
        c.pan(40.0, 0.0, 480.0);
        let [x, y] = c.camera().project(&before.target, 640, 480).unwrap();
        assert!(
            (x - 360.0).abs() < 1e-6 && (y - 240.0).abs() < 1e-6,
            "{x} {y}"
        );
        c.reset();
        assert_eq!(c, home);
    }
}
