//! The policy's input: the checkpoint's views by name from the camera frames, each arm's
//! end-effector pose and gripper openness from its joints, and the instruction. Built straight
//! from what the cameras and the robot give ([`observation_from`]) or from a debug frame.

use geomvla_model::observation::{ArmProprio, CameraView, Observation};
use geomvla_recorder::station::{ArmConfig, StationConfig};
use nalgebra::Isometry3;

use crate::debug_frame::{CameraFrame, DebugFrame};
use crate::robot_pose::gripper_open;

/// One arm's follower joints (waist … wrist_rotate, gripper joint) under its station name.
#[derive(Clone, Copy, Debug)]
pub struct ArmJoints<'a> {
    pub name: &'a str,
    pub joints: &'a [f64; 7],
}

/// What the policy is asked on: camera frames (placed in the world frame), the arms' joints
/// and the instruction.
#[derive(Clone, Copy, Debug)]
pub struct PolicyInput<'a> {
    pub cameras: &'a [CameraFrame],
    pub arms: &'a [ArmJoints<'a>],
    pub instruction: &'a str,
    /// The task objects' poses (privileged simulator state, [`crate::body_poses::task_object_poses`]); empty
    /// off the simulator. Only a policy built for the privileged-state diagnostic reads them.
    pub objects: &'a [Isometry3<f64>],
}

/// The observation of `input` for a model that expects `views` (in its order) and `arms`
/// arms. Missing views or arms are an error listing what there is.
pub fn observation_from(
    input: PolicyInput<'_>,
    station: &StationConfig,
    views: &[String],
    arms: usize,
) -> Result<Observation, String> {
    let views = camera_views(input.cameras, views)?;
    if input.arms.len() < arms {
        return Err(format!(
            "the model controls {arms} arm(s); this frame has {}",
            input.arms.len()
        ));
    }
    let proprio = input.arms[..arms]
        .iter()
        .map(|a| {
            let cfg = station
                .arms
                .iter()
                .find(|c| c.name == a.name)
                .ok_or_else(|| format!("arm `{}` is not in station `{}`", a.name, station.name))?;
            Ok(arm_proprio(cfg, a.joints))
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(Observation {
        views,
        proprio,
        instruction: input.instruction.to_string(),
        objects: input.objects.to_vec(),
    })
}

/// [`observation_from`] on what `frame` holds: its cameras, its arms' joints, its instruction.
pub fn observation(
    frame: &DebugFrame,
    station: &StationConfig,
    views: &[String],
    arms: usize,
) -> Result<Observation, String> {
    let joints: Vec<ArmJoints> = frame
        .arms
        .iter()
        .map(|a| ArmJoints {
            name: &a.name,
            joints: &a.joints,
        })
        .collect();
    let input = PolicyInput {
        cameras: &frame.cameras,
        arms: &joints,
        instruction: &frame.instruction,
        objects: &frame.objects,
    };
    observation_from(input, station, views, arms)
}

/// The model's camera views `views` (in that order) picked by name from `cameras`, depth in
/// metres. A missing view is an error listing the cameras there are. A view without valid
/// depth is passed on: the policy leaves it out of the step and says so.
pub fn camera_views(cameras: &[CameraFrame], views: &[String]) -> Result<Vec<CameraView>, String> {
    views
        .iter()
        .map(|name| {
            let cam = cameras.iter().find(|c| &c.name == name).ok_or_else(|| {
                let have: Vec<&str> = cameras.iter().map(|c| c.name.as_str()).collect();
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
        .collect()
}

/// The proprioception of `arm`'s follower at `joints` (waist … wrist_rotate, gripper joint):
/// the end-effector pose in the station base frame (forward kinematics, as
/// [`crate::robot_pose::pose_arm`] poses it) and the gripper openness.
pub fn arm_proprio(arm: &ArmConfig, joints: &[f64; 7]) -> ArmProprio {
    let q: [f64; 6] = std::array::from_fn(|i| joints[i]);
    ArmProprio {
        ee_pose_base: arm.t_base_arm * arm.follower.ee_pose(&q),
        gripper_open: gripper_open(arm, joints[6]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::debug_frame::CameraFrame;
    use geomvla_recorder::station::pinhole::CameraIntrinsics;
    use nalgebra::Isometry3;

    fn frame(names: &[&str]) -> DebugFrame {
        let k = CameraIntrinsics {
            fx: 10.0,
            fy: 10.0,
            cx: 1.5,
            cy: 1.5,
            width: 4,
            height: 4,
            depth_min: 0.1,
            depth_max: 2.0,
        };
        DebugFrame {
            cameras: names
                .iter()
                .map(|n| CameraFrame {
                    name: n.to_string(),
                    intrinsics: k,
                    t_world_cam: Isometry3::translation(0.0, 0.0, 1.0),
                    rgb: vec![7; 48],
                    depth_mm: vec![1250; 16],
                    body_id: Vec::new(),
                })
                .collect(),
            instruction: "stack".into(),
            ..DebugFrame::default()
        }
    }

    #[test]
    fn views_are_picked_by_name_in_the_model_order_with_depth_in_metres() {
        let station = StationConfig::builtin_sim().unwrap();
        let obs = observation(
            &frame(&["front", "back", "wrist"]),
            &station,
            &["wrist".into(), "front".into()],
            0,
        )
        .unwrap();
        let names: Vec<&str> = obs.views.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["wrist", "front"]);
        assert_eq!(obs.views[0].depth_m[5], 1.25);
        assert_eq!(obs.instruction, "stack");
    }

    #[test]
    fn a_missing_view_or_arm_is_named() {
        let station = StationConfig::builtin_sim().unwrap();
        let e = observation(&frame(&["back"]), &station, &["front".into()], 0).unwrap_err();
        assert!(e.contains("`front`") && e.contains("[back]"), "{e}");
        let e = observation(&frame(&["front"]), &station, &["front".into()], 1).unwrap_err();
        assert!(e.contains("1 arm(s)"), "{e}");
    }
}
