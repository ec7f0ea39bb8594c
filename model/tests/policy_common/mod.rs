//! A synthetic but geometrically consistent observation for the policy tests: a camera
//! looking down at a table plane and a second, tilted one; depth is the true plane depth.

#![allow(dead_code)]

use geomvla_model::observation::{ArmProprio, CameraView, Observation};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// A `w×h` view at `t_base_cam` seeing the plane `z = 0` of the base frame.
pub fn view(name: &str, w: u32, h: u32, t_base_cam: Isometry3<f64>) -> CameraView {
    let (fx, fy) = (0.9 * w as f64, 0.9 * w as f64);
    let (cx, cy) = (w as f64 / 2.0 - 0.5, h as f64 / 2.0 - 0.5);
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    let mut depth = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            // Ray through the pixel, intersected with z = 0 in the base frame.
            let dir_cam = Vector3::new((x as f64 - cx) / fx, (y as f64 - cy) / fy, 1.0);
            let o = t_base_cam.translation.vector;
            let d = t_base_cam.rotation * dir_cam;
            let s = -o.z / d.z;
            let p = o + d * s;
            let checker = ((p.x * 20.0).floor() + (p.y * 20.0).floor()) as i64 % 2 == 0;
            rgb.extend([
                if checker { 200 } else { 40 },
                ((x * 255) / w.max(1)) as u8,
                ((y * 255) / h.max(1)) as u8,
            ]);
            // One invalid depth sample to exercise the lifting fallback.
            depth.push(if x == 3 && y == 2 { 0.0 } else { s as f32 });
        }
    }
    CameraView {
        name: name.into(),
        width: w,
        height: h,
        rgb,
        depth_m: depth,
        fx,
        fy,
        cx,
        cy,
        t_base_cam,
    }
}

/// Camera at `eye` looking at `target` (optical frame: z forward, y down).
pub fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Two views (front + wrist) and one arm, sized for the tiny preset.
pub fn tiny_observation() -> Observation {
    Observation {
        views: vec![
            view(
                "front",
                48,
                40,
                look_at(Point3::new(-0.2, 0.0, 0.6), Point3::new(0.35, 0.0, 0.0)),
            ),
            view(
                "wrist",
                32,
                32,
                look_at(Point3::new(0.3, 0.1, 0.3), Point3::new(0.35, 0.05, 0.0)),
            ),
        ],
        proprio: vec![ArmProprio {
            ee_pose_base: Isometry3::from_parts(
                Translation3::new(0.3, 0.05, 0.25),
                UnitQuaternion::from_euler_angles(3.0, 0.1, -0.2),
            ),
            gripper_open: 1.0,
        }],
        instruction: "put the red block in the bowl".into(),
        objects: Vec::new(),
    }
}
