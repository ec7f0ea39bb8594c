//! What the cameras saw at one step: calibrated RGB-D frames in the world frame and the point
//! cloud lifted from them.

use geomvla_recorder::episode::{Step, camera_frame_id};
use geomvla_recorder::station::frame::{DEPTH_INVALID, RgbdFrame};
use geomvla_recorder::station::pinhole::CameraIntrinsics;
use nalgebra::{Isometry3, Point3};

use crate::debug_frame::{CameraFrame, PointCloud};

/// Default pixel stride of the lifted cloud: every 3rd pixel in x and y, about 100 k points
/// for three 640×480 cameras (replay, run, eval, the Debug screen's episodes).
pub const DEFAULT_CLOUD_STRIDE: usize = 3;
/// The simulated station's cloud in the GUI (Collect and the Debug screen's rollouts): every
/// 2nd pixel, drawn locally and never streamed.
pub const SIM_GUI_CLOUD_STRIDE: usize = 2;
/// The demo's `.rrd` cloud: every 6th pixel, to keep the file small.
pub const DEMO_CLOUD_STRIDE: usize = 6;

/// A camera frame from an RGB-D capture, its intrinsics and `T_world_cam`.
pub fn camera_frame(
    frame: &RgbdFrame,
    intrinsics: CameraIntrinsics,
    t_world_cam: Isometry3<f64>,
) -> CameraFrame {
    CameraFrame {
        name: frame.camera.clone(),
        intrinsics,
        t_world_cam,
        rgb: frame.color.clone(),
        depth_mm: frame.depth_mm.clone(),
        body_id: frame.body_id.clone(),
    }
}

/// The camera frames of a recorded step, placed by the step's `/tf` camera transforms.
/// A camera without a transform is an error naming it.
pub fn step_cameras(step: &Step) -> Result<Vec<CameraFrame>, String> {
    step.frames
        .iter()
        .map(|f| {
            let name = &f.frame.camera;
            let t = step.transform(&camera_frame_id(name)).ok_or_else(|| {
                format!(
                    "camera `{name}` has no `/tf` transform `{}`",
                    camera_frame_id(name)
                )
            })?;
            Ok(camera_frame(&f.frame, f.intrinsics, t.t_parent_child))
        })
        .collect()
}

/// Lifts every `stride`-th pixel (in x and y) with valid depth of every camera into the world
/// frame, coloured by its pixel. Pixels are sampled at `(stride·i, stride·j)`.
pub fn lift_cloud(cameras: &[CameraFrame], stride: usize) -> PointCloud {
    let stride = stride.max(1);
    let mut cloud = PointCloud::default();
    for cam in cameras {
        let k = &cam.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        if cam.depth_mm.len() != w * h || cam.rgb.len() != 3 * w * h {
            continue;
        }
        let m = cam.t_world_cam.to_homogeneous().cast::<f32>();
        for v in (0..h).step_by(stride) {
            for u in (0..w).step_by(stride) {
                let i = v * w + u;
                let d = cam.depth_mm[i];
                if d == DEPTH_INVALID || !k.depth_valid(d as f64 / 1000.0) {
                    continue;
                }
                let p = k.unproject(u as f64, v as f64, d as f64 / 1000.0);
                let q = m.transform_point(&Point3::new(p.x as f32, p.y as f32, p.z as f32));
                cloud.positions.push([q.x, q.y, q.z]);
                cloud
                    .colors
                    .push([cam.rgb[3 * i], cam.rgb[3 * i + 1], cam.rgb[3 * i + 2]]);
            }
        }
    }
    cloud
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn camera() -> CameraFrame {
        let k = CameraIntrinsics {
            fx: 50.0,
            fy: 55.0,
            cx: 15.5,
            cy: 11.5,
            width: 32,
            height: 24,
            depth_min: 0.1,
            depth_max: 3.0,
        };
        let depth_mm = (0..32 * 24)
            .map(|i| {
                if i % 7 == 0 {
                    0
                } else {
                    500 + (i % 300) as u16
                }
            })
            .collect();
        CameraFrame {
            name: "front".into(),
            intrinsics: k,
            t_world_cam: Isometry3::from_parts(
                Translation3::new(0.3, -0.2, 0.8),
                UnitQuaternion::from_euler_angles(2.5, 0.1, -0.4),
            ),
            rgb: (0..32 * 24 * 3).map(|i| (i % 251) as u8).collect(),
            depth_mm,
            body_id: Vec::new(),
        }
    }

    #[test]
    fn lifted_points_project_back_onto_their_pixels() {
        let cam = camera();
        let cloud = lift_cloud(std::slice::from_ref(&cam), 2);
        let expected: Vec<(usize, usize)> = (0..24)
            .step_by(2)
            .flat_map(|v| (0..32).step_by(2).map(move |u| (u, v)))
            .filter(|&(u, v)| cam.depth_mm[v * 32 + u] != 0)
            .collect();
        assert_eq!(cloud.len(), expected.len());
        let t_cam_world = cam.t_world_cam.inverse();
        for (p, &(u, v)) in cloud.positions.iter().zip(&expected) {
            let q = t_cam_world * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let px = cam.intrinsics.project(&q).unwrap();
            assert!((px.x - u as f64).abs() < 1e-3 && (px.y - v as f64).abs() < 1e-3);
            let z = cam.depth_mm[v * 32 + u] as f64 / 1000.0;
            assert!((q.z - z).abs() < 1e-5);
        }
        let i = expected[3].1 * 32 + expected[3].0;
        assert_eq!(
            cloud.colors[3],
            [cam.rgb[3 * i], cam.rgb[3 * i + 1], cam.rgb[3 * i + 2]]
        );
    }

    #[test]
    fn depth_outside_the_sensor_range_is_not_lifted() {
        let mut cam = camera();
        cam.depth_mm.iter_mut().for_each(|d| *d = 5000);
        assert!(lift_cloud(&[cam], 1).is_empty());
    }
}
