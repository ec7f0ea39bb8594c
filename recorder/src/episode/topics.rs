//! Topic names of an episode (the layout in `episode/mod.rs`).

/// Transforms between named frames (`foxglove.FrameTransforms`).
pub const TF: &str = "/tf";
/// Joint targets of every arm per control tick (`geomvla.Action`).
pub const ACTION: &str = "/action";
/// Ground-truth simulator body poses (`geomvla.BodyPoses`).
pub const BODY_POSES: &str = "/sim/body_poses";

/// JPEG colour images of a camera (`foxglove.CompressedImage`).
pub fn color(camera: &str) -> String {
    format!("/{camera}/color")
}

/// Depth images of a camera, u16 millimetres (`foxglove.RawImage`, `16UC1`).
pub fn depth(camera: &str) -> String {
    format!("/{camera}/depth")
}

/// Intrinsics of a camera (`foxglove.CameraCalibration`).
pub fn calibration(camera: &str) -> String {
    format!("/{camera}/calibration")
}

/// Simulated body ids per pixel (`foxglove.RawImage`, `mono16`).
pub fn body_id(camera: &str) -> String {
    format!("/{camera}/body_id")
}

/// Measured follower joint states of an arm (`foxglove.JointStates`).
pub fn follower(arm: &str) -> String {
    format!("/follower_{arm}/joint_states")
}

/// Measured leader joint states of an arm (`foxglove.JointStates`).
pub fn leader(arm: &str) -> String {
    format!("/leader_{arm}/joint_states")
}

/// End-effector pose of an arm in its base frame (`foxglove.PoseInFrame`).
pub fn ee_pose(arm: &str) -> String {
    format!("/{arm}/ee_pose")
}
