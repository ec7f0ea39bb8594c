//! The policy's input built from a debug frame: the checkpoint's views by name, each arm's
//! end-effector pose and gripper openness.

use geomvla_model::observation::{ArmProprio, CameraView, Observation};
use geomvla_recorder::station::StationConfig;

use crate::debug_frame::DebugFrame;
use crate::robot_pose::gripper_open;

/// The observation of `frame` for a model that expects `views` (in its order) and `arms`
/// arms. Missing views or arms are an error listing what the frame has.
pub fn observation(
    frame: &DebugFrame,
    station: &StationConfig,
    views: &[String],
    arms: usize,
) -> Result<Observation, String> {
    let views = views
        .iter()
        .map(|name| {
            let cam = frame
                .cameras
                .iter()
                .find(|c| &c.name == name)
                .ok_or_else(|| {
                    let have: Vec<&str> = frame.cameras.iter().map(|c| c.name.as_str()).collect();
                    format!(
                        "the model needs camera view `{name}`; this frame has [{}]",
                        have.join(", ")
                    )
                })?;
            let k = &cam.intrinsics;
            Ok(CameraView {
                name: cam.name.clone(),
                width: k.width,
                height: k.height,
                rgb: cam.rgb.clone(),
                depth_m: cam.depth_mm.iter().map(|&d| d as f32 * 1e-3).collect(),
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
                t_base_cam: cam.t_world_cam,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    if frame.arms.len() < arms {
        return Err(format!(
            "the model controls {arms} arm(s); this frame has {}",
            frame.arms.len()
        ));
    }
    let proprio = frame.arms[..arms]
        .iter()
        .map(|a| {
            let cfg = station
                .arms
                .iter()
                .find(|c| c.name == a.name)
                .ok_or_else(|| format!("arm `{}` is not in station `{}`", a.name, station.name))?;
            Ok(ArmProprio {
                ee_pose_base: a.ee_pose,
                gripper_open: gripper_open(cfg, a.joints[6]),
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(Observation {
        views,
        proprio,
        instruction: frame.instruction.clone(),
    })
}
