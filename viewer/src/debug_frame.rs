//! One frame of the visual debugger: what the policy saw and predicted at one step, in the
//! station's world frame (`base`, the right follower's base on the built-in station).
//!
//! The Rerun logger, the GUI's 3D view and the headless snapshots all draw from this one type,
//! so they always show the same data.

use geomvla_recorder::station::kinematics::ArmModel;
use geomvla_recorder::station::pinhole::CameraIntrinsics;
use nalgebra::Isometry3;
use std::sync::Arc;

/// Steps of the demonstrator's future kept with each recorded or simulated frame (the
/// longest action chunk of the presets); a chunk is compared over the steps both have.
pub const RECORDED_FUTURE_STEPS: usize = 16;

/// A camera at one step: image, depth and where it is.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    /// Camera name as in the station config (`front`, `back`, `wrist`).
    pub name: String,
    /// Intrinsics, including image size and depth range.
    pub intrinsics: CameraIntrinsics,
    /// `T_world_cam` in the optical convention (x right, y down, z forward).
    pub t_world_cam: Isometry3<f64>,
    /// RGB8, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
    /// Depth in millimetres, 0 = invalid, `width * height` values.
    pub depth_mm: Vec<u16>,
    /// The body each pixel shows (`width * height` ids; simulated cameras only, else empty);
    /// [`DebugFrame::body_names`] names them.
    pub body_id: Vec<u16>,
}

/// The lifted point cloud: camera pixels unprojected with their depth into the world frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// World positions in metres.
    pub positions: Vec<[f32; 3]>,
    /// RGB colour of each point.
    pub colors: Vec<[u8; 3]>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// One arm posed at one step.
#[derive(Clone, Debug)]
pub struct ArmPose {
    /// Arm name (`right`, `left`).
    pub name: String,
    /// The follower's kinematic model (links, visuals), shared between frames.
    pub model: Arc<ArmModel>,
    /// `T_world_arm_base`.
    pub t_world_base: Isometry3<f64>,
    /// Follower joint positions, waist … wrist_rotate then the gripper joint (radians).
    pub joints: [f64; 7],
    /// Finger joint value used for the visual (metres from the centre line).
    pub finger: f64,
    /// `T_world_link` of every link of `model`, in `model.links` order (forward kinematics of
    /// `joints`).
    pub link_poses: Vec<Isometry3<f64>>,
    /// `T_world_ee` (the tool centre point).
    pub ee_pose: Isometry3<f64>,
}

/// One step of an end-effector path (predicted or recorded).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EePathStep {
    /// `T_world_ee`.
    pub pose: Isometry3<f64>,
    /// Gripper openness in [0, 1] (1 = open).
    pub gripper_open: f64,
}

/// Timings of one policy query, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// VLM (Florence-2) and lifting.
    pub vlm_ms: f64,
    /// 3D scene trajectory denoiser.
    pub trajectory_ms: f64,
    /// 3D action denoiser (and joint denoiser).
    pub action_ms: f64,
    /// Extra full denoising of the displayed trajectories.
    pub display_ms: f64,
    /// The whole query.
    pub total_ms: f64,
}

/// What the policy predicted at one query, in the world frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicyFrame {
    /// The 400 (20×20) scene anchors `q⁽⁰⁾`.
    pub anchors: Vec<[f32; 3]>,
    /// Whether each anchor had valid depth.
    pub anchor_valid: Vec<bool>,
    /// Per anchor, its trajectory as `H + 1` points: the anchor, then the `H` predicted future
    /// positions; empty for an anchor without valid depth (the policy predicts none for it).
    pub trajectories: Vec<Vec<[f32; 3]>>,
    /// Lifted patch tokens of every view (positions).
    pub tokens: Vec<[f32; 3]>,
    /// Per token, the norm of its feature (for colouring).
    pub token_norms: Vec<f32>,
    /// The predicted action chunk, `[arm][step]`.
    pub actions: Vec<Vec<EePathStep>>,
    /// Whether the checkpoint's weights were trained (random-initialised ones say so).
    pub trained: bool,
    /// Stage timings of the query.
    pub timings: StageTimings,
    /// What the query had to work around, as sentences (e.g. a view left out for lack of
    /// depth).
    pub warnings: Vec<String>,
}

/// Error of a predicted chunk against what the demonstrator did next.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActionError {
    /// Mean end-effector position error over the compared steps, metres.
    pub translation_m: f64,
    /// Mean end-effector rotation error (geodesic angle), degrees.
    pub rotation_deg: f64,
    /// Mean absolute gripper-openness error in [0, 1].
    pub gripper: f64,
    /// Number of (arm, step) pairs compared.
    pub steps: usize,
}

/// Everything the debugger shows at one step.
#[derive(Clone, Debug, Default)]
pub struct DebugFrame {
    /// Step index in the episode (the `frame` timeline).
    pub frame: u64,
    /// Seconds since the start of the episode (the `time` timeline).
    pub time_s: f64,
    /// Instruction of the episode.
    pub instruction: String,
    /// Cameras in episode order.
    pub cameras: Vec<CameraFrame>,
    /// The lifted cloud of all cameras.
    pub cloud: PointCloud,
    /// Names of the simulated bodies the cameras' body-id images show, by id (empty off the
    /// simulator).
    pub body_names: Vec<(u16, String)>,
    /// The task objects' poses in the world frame, in the task's order: the privileged state
    /// a diagnostic policy reads (`GeomVlaConfig::privileged_objects`). Simulated frames have
    /// them; a replay fills them in for such a policy only
    /// (`EpisodeSource::object_poses`); empty elsewhere.
    pub objects: Vec<nalgebra::Isometry3<f64>>,
    /// Arms in episode order.
    pub arms: Vec<ArmPose>,
    /// The policy's prediction, on steps where it was queried.
    pub prediction: Option<PolicyFrame>,
    /// What the demonstrator actually did next, `[arm][step]`, starting after this step
    /// (replays only; empty live).
    pub recorded_future: Vec<Vec<EePathStep>>,
    /// Prediction against `recorded_future`, when both exist.
    pub action_error: Option<ActionError>,
    /// The same query asked again another way (other flow-noise seeds, another
    /// instruction), to question `prediction`; empty unless asked for.
    pub alternatives: Vec<AlternativePrediction>,
}

/// A prediction on the same frame as [`DebugFrame::prediction`] with one thing changed: the
/// seed, the instruction or the checkpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct AlternativePrediction {
    /// The flow-noise seed it was sampled with.
    pub seed: u64,
    /// The instruction it was asked with, when not the frame's own.
    pub instruction: Option<String>,
    /// The other checkpoint that predicted it, when not the frame's own policy.
    pub checkpoint: Option<String>,
    pub prediction: PolicyFrame,
}
