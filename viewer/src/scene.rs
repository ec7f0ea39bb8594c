//! What the cameras saw at one step: calibrated RGB-D frames in the world frame and the point
//! cloud lifted from them.

use geomvla_recorder::camera::CameraIntrinsics;
use geomvla_recorder::episode::{Step, camera_frame_id};
use geomvla_recorder::frame::{DEPTH_INVALID, RgbdFrame};
use nalgebra::{Isometry3, Point3};

use crate::debug_frame::{CameraFrame, PointCloud};

/// Default pixel stride of the lifted cloud: every 3rd pixel in x and y, about 100 k points
/// for three 640×480 cameras.
pub const DEFAULT_CLOUD_STRIDE: usize = 3;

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
