//! Entity paths and timelines of the Rerun stream (README "Rerun entity layout").

/// Sequence timeline: the episode step.
pub const FRAME_TIMELINE: &str = "frame";
/// Duration timeline: seconds since the start of the episode.
pub const TIME_TIMELINE: &str = "time";

/// Root of everything 3D (world = station base frame, z up).
pub const WORLD: &str = "world";
/// The lifted, coloured point cloud.
pub const POINTS: &str = "world/scene/points";
/// Lifted VLM patch tokens, coloured by feature norm.
pub const TOKENS: &str = "world/scene/tokens";
/// The 400 scene anchors.
pub const ANCHORS: &str = "world/prediction/anchors";
/// The anchors' predicted trajectories, one strip of H + 1 points per anchor.
pub const TRAJECTORIES: &str = "world/prediction/trajectories";
/// The trajectories' points, coloured by future step.
pub const TRAJECTORY_POINTS: &str = "world/prediction/trajectory_points";
/// Episode-level text (instruction, untrained-weights warning, summaries).
pub const LOG: &str = "log";

/// A camera: `Transform3D` (`T_world_cam`) and `Pinhole`.
pub fn camera(name: &str) -> String {
    format!("world/cameras/{name}")
}

/// A camera's colour image.
pub fn camera_image(name: &str) -> String {
    format!("world/cameras/{name}/image")
}

/// A camera's depth image (millimetres).
pub fn camera_depth(name: &str) -> String {
    format!("world/cameras/{name}/depth")
}

/// An arm's base: static `Transform3D` (`T_world_base`).
pub fn arm(arm: &str) -> String {
    format!("world/robot/{arm}")
}

/// One link of an arm: `Transform3D` (`T_base_link`) per step, visuals below it.
pub fn link(arm: &str, link: &str) -> String {
    format!("world/robot/{arm}/{link}")
}

/// One visual primitive of a link (static).
pub fn link_visual(arm: &str, link: &str, k: usize) -> String {
    format!("world/robot/{arm}/{link}/visual_{k}")
}

/// An arm's predicted action chunk: end-effector path (`LineStrips3D`).
pub fn predicted_path(arm: &str) -> String {
    format!("world/prediction/actions/{arm}")
}

/// What the demonstrator did next: end-effector path (`LineStrips3D`).
pub fn recorded_path(arm: &str) -> String {
    format!("world/recorded/actions/{arm}")
}

/// A joint position scalar.
pub fn joint_scalar(arm: &str, joint: &str) -> String {
    format!("plots/joints/{arm}/{joint}")
}

/// A gripper openness scalar (0 closed … 1 open): `which` is `predicted` (the chunk's first
/// step) or `recorded` (the demonstrator's next step).
pub fn gripper_scalar(arm: &str, which: &str) -> String {
    format!("plots/gripper/{arm}/{which}")
}

/// A per-stage timing scalar, milliseconds.
pub fn timing_scalar(stage: &str) -> String {
    format!("plots/timings/{stage}_ms")
}

/// A per-query action error scalar.
pub fn error_scalar(kind: &str) -> String {
    format!("plots/action_error/{kind}")
}

/// The logger's own health scalars (queue drops).
pub fn logger_scalar(kind: &str) -> String {
    format!("plots/logger/{kind}")
}

/// `calib check`: a camera's calibration overlay per checked frame (its colour image with the
/// rendered robot and table outlined and depth that is off in red).
pub fn calibration_overlay(camera: &str) -> String {
    format!("calibration/{camera}/overlay")
}

/// `calib check`: a camera's median depth residual per checked frame, millimetres.
pub fn calibration_residual(camera: &str) -> String {
    format!("calibration/{camera}/depth_residual_mm")
}
