//! Conversions between the recorder's types and the episode's protobuf messages.

use nalgebra::Isometry3;
use prost::bytes::Bytes;

use super::jpeg::{decode_rgb8, encode_jpeg};
use super::schema::{foxglove, geomvla, pose_from_foxglove, pose_to_foxglove, timestamp};
use crate::station::arm::{JOINT_NAMES, JOINTS, JointState};
use crate::station::pinhole::CameraIntrinsics;

/// Foxglove `RawImage` encoding of depth images: one little-endian u16 (millimetres) per pixel.
pub const DEPTH_ENCODING: &str = "16UC1";
/// Foxglove `RawImage` encoding of body-id images: one little-endian u16 body id per pixel.
pub const BODY_ID_ENCODING: &str = "mono16";

/// A rigid transform between two named frames, `T_parent_child` (maps points in the child
/// frame into the parent frame), published on `/tf`.
#[derive(Clone, Debug, PartialEq)]
pub struct Transform {
    /// Parent frame name.
    pub parent: String,
    /// Child frame name.
    pub child: String,
    /// `T_parent_child`.
    pub t_parent_child: Isometry3<f64>,
}

/// Ground-truth pose of one simulated body.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyPose {
    /// Body id as it appears in the body-id images.
    pub id: u16,
    /// Body name.
    pub name: String,
    /// `T_frame_body` in the frame named by the message.
    pub t_frame_body: Isometry3<f64>,
}

/// Frame id of a camera's images and calibration (optical convention). Publish the camera's
/// pose on `/tf` with this child frame so Foxglove places the images.
pub fn camera_frame_id(camera: &str) -> String {
    format!("{camera}_optical")
}

/// Frame id of an arm's base frame, in which its end-effector pose is given.
pub fn arm_base_frame_id(arm: &str) -> String {
    format!("{arm}_base")
}

/// A joint state as `foxglove.JointStates`, joints named in [`JOINT_NAMES`] order.
pub fn joint_states_msg(stamp_ns: u64, js: &JointState) -> foxglove::JointStates {
    foxglove::JointStates {
        timestamp: Some(timestamp(stamp_ns)),
        joints: (0..JOINTS)
            .map(|i| foxglove::JointState {
                name: JOINT_NAMES[i].to_string(),
                position: Some(js.position[i]),
                velocity: Some(js.velocity[i]),
                acceleration: None,
                effort: Some(js.effort[i]),
            })
            .collect(),
    }
}

/// Back to a [`JointState`]: every joint of [`JOINT_NAMES`] must be present (any order).
pub fn joint_state_from_msg(msg: &foxglove::JointStates) -> Result<JointState, String> {
    let mut js = JointState::default();
    for (i, name) in JOINT_NAMES.iter().enumerate() {
        let j = msg
            .joints
            .iter()
            .find(|j| j.name == *name)
            .ok_or_else(|| format!("joint `{name}` missing"))?;
        js.position[i] = j.position.unwrap_or(f64::NAN);
        js.velocity[i] = j.velocity.unwrap_or(0.0);
        js.effort[i] = j.effort.unwrap_or(0.0);
    }
    Ok(js)
}

/// Joint targets of every arm as `geomvla.Action`.
pub fn action_msg(stamp_ns: u64, arms: &[(&str, &[f64; JOINTS])]) -> geomvla::Action {
    geomvla::Action {
        timestamp: Some(timestamp(stamp_ns)),
        arms: arms
            .iter()
            .map(|(arm, t)| geomvla::ArmTargets {
                arm: arm.to_string(),
                position: t.to_vec(),
            })
            .collect(),
    }
}

/// The seven targets of `arm` in an action message; an action without that arm, or with
/// another number of targets, is malformed (an error, never "no action").
pub fn action_for_arm(msg: &geomvla::Action, arm: &str) -> Result<[f64; JOINTS], String> {
    let a = msg.arms.iter().find(|a| a.arm == arm).ok_or_else(|| {
        let has: Vec<&str> = msg.arms.iter().map(|a| a.arm.as_str()).collect();
        format!(
            "the action has no targets for arm `{arm}` (it has [{}])",
            has.join(", ")
        )
    })?;
    a.position.as_slice().try_into().map_err(|_| {
        format!(
            "arm `{arm}` has {} action targets, expected {JOINTS}",
            a.position.len()
        )
    })
}

/// An end-effector pose `T_base_ee` as `foxglove.PoseInFrame` in the arm's base frame.
pub fn ee_pose_msg(stamp_ns: u64, arm: &str, t_base_ee: &Isometry3<f64>) -> foxglove::PoseInFrame {
    foxglove::PoseInFrame {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: arm_base_frame_id(arm),
        pose: Some(pose_to_foxglove(t_base_ee)),
    }
}

/// Back to `T_base_ee`; a message without a (complete, finite) pose is an error.
pub fn ee_pose_from_msg(msg: &foxglove::PoseInFrame) -> Result<Isometry3<f64>, String> {
    pose_from_foxglove(msg.pose.as_ref().ok_or("the message has no pose")?)
}

/// Transforms as `foxglove.FrameTransforms`.
pub fn transforms_msg(stamp_ns: u64, transforms: &[Transform]) -> foxglove::FrameTransforms {
    foxglove::FrameTransforms {
        transforms: transforms
            .iter()
            .map(|t| {
                let p = pose_to_foxglove(&t.t_parent_child);
                foxglove::FrameTransform {
                    timestamp: Some(timestamp(stamp_ns)),
                    parent_frame_id: t.parent.clone(),
                    child_frame_id: t.child.clone(),
                    translation: p.position,
                    rotation: p.orientation,
                }
            })
            .collect(),
    }
}

/// Back to [`Transform`]s; a transform without a complete, finite pose is an error naming
/// its child frame.
pub fn transforms_from_msg(msg: &foxglove::FrameTransforms) -> Result<Vec<Transform>, String> {
    msg.transforms
        .iter()
        .map(|t| {
            let pose = pose_from_foxglove(&foxglove::Pose {
                position: t.translation,
                orientation: t.rotation,
            })
            .map_err(|e| format!("transform to `{}`: {e}", t.child_frame_id))?;
            Ok(Transform {
                parent: t.parent_frame_id.clone(),
                child: t.child_frame_id.clone(),
                t_parent_child: pose,
            })
        })
        .collect()
}

/// Simulator body poses as `geomvla.BodyPoses` in frame `frame_id`.
pub fn body_poses_msg(stamp_ns: u64, frame_id: &str, bodies: &[BodyPose]) -> geomvla::BodyPoses {
    geomvla::BodyPoses {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: frame_id.to_string(),
        bodies: bodies
            .iter()
            .map(|b| geomvla::BodyPose {
                id: b.id as u32,
                name: b.name.clone(),
                pose: Some(pose_to_foxglove(&b.t_frame_body)),
            })
            .collect(),
    }
}

/// Back to [`BodyPose`]s; a body without a complete, finite pose, or with an id beyond
/// 16 bits, is an error naming it.
pub fn body_poses_from_msg(msg: &geomvla::BodyPoses) -> Result<Vec<BodyPose>, String> {
    msg.bodies
        .iter()
        .map(|b| {
            let bad = |e: String| format!("body {} `{}`: {e}", b.id, b.name);
            let id = u16::try_from(b.id).map_err(|_| bad("the id does not fit 16 bits".into()))?;
            let pose = b.pose.as_ref().ok_or_else(|| bad("no pose".into()))?;
            Ok(BodyPose {
                id,
                name: b.name.clone(),
                t_frame_body: pose_from_foxglove(pose).map_err(bad)?,
            })
        })
        .collect()
}

/// Pinhole intrinsics as `foxglove.CameraCalibration` (no distortion: `plumb_bob`, D = 0).
pub fn calibration_msg(
    stamp_ns: u64,
    camera: &str,
    k: &CameraIntrinsics,
) -> foxglove::CameraCalibration {
    foxglove::CameraCalibration {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: camera_frame_id(camera),
        width: k.width,
        height: k.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// Back to intrinsics; the depth range is not part of Foxglove's calibration and comes from
/// the episode metadata.
pub fn intrinsics_from_msg(
    msg: &foxglove::CameraCalibration,
    depth_min: f64,
    depth_max: f64,
) -> Result<CameraIntrinsics, String> {
    if msg.k.len() != 9 {
        return Err(format!(
            "calibration K has {} values, expected 9",
            msg.k.len()
        ));
    }
    Ok(CameraIntrinsics {
        fx: msg.k[0],
        fy: msg.k[4],
        cx: msg.k[2],
        cy: msg.k[5],
        width: msg.width,
        height: msg.height,
        depth_min,
        depth_max,
    })
}

/// RGB8 pixels as a JPEG `foxglove.CompressedImage` with the given quality (1–100)
/// ([`encode_jpeg`]).
pub fn jpeg_msg(
    stamp_ns: u64,
    camera: &str,
    rgb: &[u8],
    width: u32,
    height: u32,
    quality: u8,
) -> Result<foxglove::CompressedImage, String> {
    let data = encode_jpeg(camera, rgb, width, height, quality)?;
    Ok(foxglove::CompressedImage {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: camera_frame_id(camera),
        data: Bytes::from(data),
        format: "jpeg".into(),
    })
}

/// Decodes a compressed image (JPEG or PNG) to RGB8 pixels with its size.
pub fn decode_color(msg: &foxglove::CompressedImage) -> Result<(u32, u32, Vec<u8>), String> {
    decode_rgb8(&msg.data).map_err(|e| format!("{} image does not decode: {e}", msg.format))
}

/// u16 pixels as a `foxglove.RawImage` with the given encoding (little-endian, packed rows).
pub fn u16_image_msg(
    stamp_ns: u64,
    camera: &str,
    pixels: &[u16],
    width: u32,
    height: u32,
    encoding: &str,
) -> foxglove::RawImage {
    let mut data = Vec::with_capacity(pixels.len() * 2);
    for p in pixels {
        data.extend_from_slice(&p.to_le_bytes());
    }
    foxglove::RawImage {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: camera_frame_id(camera),
        width,
        height,
        encoding: encoding.into(),
        step: width * 2,
        data: Bytes::from(data),
    }
}

/// Back to u16 pixels; the encoding must be `expected` with 2 bytes per pixel.
pub fn u16_image_from_msg(msg: &foxglove::RawImage, expected: &str) -> Result<Vec<u16>, String> {
    if msg.encoding != expected {
        return Err(format!(
            "encoding `{}`, expected `{expected}`",
            msg.encoding
        ));
    }
    let (w, h) = (msg.width as usize, msg.height as usize);
    let step = msg.step as usize;
    if step < w * 2 || msg.data.len() < step * h {
        return Err(format!(
            "{}×{} image with step {} has only {} bytes",
            w,
            h,
            step,
            msg.data.len()
        ));
    }
    let mut out = Vec::with_capacity(w * h);
    for row in msg.data.chunks_exact(step).take(h) {
        out.extend(
            row[..w * 2]
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]])),
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Malformed messages are errors that say what is wrong, never "no action" or the
    /// identity pose.
    #[test]
    fn malformed_actions_and_poses_are_errors_not_fallbacks() {
        let q = [0.1, -0.2, 0.3, 0.0, 0.5, -0.6, 0.9];
        let ok = action_msg(7, &[("right", &q)]);
        assert_eq!(action_for_arm(&ok, "right"), Ok(q));
        let e = action_for_arm(&ok, "left").unwrap_err();
        assert!(
            e.contains("no targets for arm `left`") && e.contains("[right]"),
            "{e}"
        );
        let mut short = ok.clone();
        short.arms[0].position.pop();
        let e = action_for_arm(&short, "right").unwrap_err();
        assert!(e.contains("6 action targets, expected 7"), "{e}");

        let t = Isometry3::translation(0.1, 0.2, 0.3);
        let good = ee_pose_msg(7, "right", &t);
        assert_eq!(ee_pose_from_msg(&good), Ok(t));
        let mut no_pose = good.clone();
        no_pose.pose = None;
        assert!(ee_pose_from_msg(&no_pose).unwrap_err().contains("no pose"));
        let mut no_rotation = good.clone();
        no_rotation.pose.as_mut().unwrap().orientation = None;
        assert!(
            ee_pose_from_msg(&no_rotation)
                .unwrap_err()
                .contains("no orientation")
        );
        let mut zero = good.clone();
        zero.pose.as_mut().unwrap().orientation = Some(Default::default());
        assert!(
            ee_pose_from_msg(&zero)
                .unwrap_err()
                .contains("zero quaternion")
        );
        let mut nan = good;
        nan.pose.as_mut().unwrap().position.as_mut().unwrap().y = f64::NAN;
        assert!(ee_pose_from_msg(&nan).unwrap_err().contains("non-finite"));

        let tf = transforms_msg(
            7,
            &[Transform {
                parent: "base".into(),
                child: "front".into(),
                t_parent_child: t,
            }],
        );
        assert_eq!(transforms_from_msg(&tf).unwrap()[0].t_parent_child, t);
        let mut broken = tf;
        broken.transforms[0].translation = None;
        let e = transforms_from_msg(&broken).unwrap_err();
        assert!(
            e.contains("transform to `front`") && e.contains("no position"),
            "{e}"
        );

        let bodies = [BodyPose {
            id: 3,
            name: "red block".into(),
            t_frame_body: t,
        }];
        let msg = body_poses_msg(7, "base", &bodies);
        assert_eq!(body_poses_from_msg(&msg).unwrap(), bodies);
        let mut missing = msg.clone();
        missing.bodies[0].pose = None;
        let e = body_poses_from_msg(&missing).unwrap_err();
        assert!(e.contains("body 3 `red block`: no pose"), "{e}");
        let mut wide = msg;
        wide.bodies[0].id = 70_000;
        assert!(body_poses_from_msg(&wide).unwrap_err().contains("16 bits"));
    }
}
