//! What one policy step returns, as plain Rust values for the viewer and the robot loop.

use nalgebra::{Isometry3, Point3};

/// One action of the chunk for one arm.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionStep {
    /// Commanded end-effector pose in the arm's base frame (metres).
    pub ee_pose_base: Isometry3<f64>,
    /// Predicted probability that the gripper is open, `σ(logit)`.
    pub gripper_open: f64,
}

/// One lifted VLM patch token (for drawing).
#[derive(Clone, Debug, PartialEq)]
pub struct SceneToken {
    /// Index of the camera view it came from.
    pub view: usize,
    /// Base-frame position, metres.
    pub position_base: [f64; 3],
    /// L2 norm of its motion-aware feature `f_v^mot`.
    pub feature_norm: f64,
    /// Whether its patch had valid depth (else it sits at the median depth on its ray, drawn
    /// but masked out of every attention).
    pub valid_depth: bool,
}

/// Something a step had to work around, reported with its prediction (and shown by the GUI
/// and the Rerun stream), e.g. a wrist camera pressed against an object.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StepWarning {
    /// The view had no valid depth at any patch centre: its tokens were left out of the step.
    ViewWithoutDepth {
        /// Camera view name.
        view: String,
        /// Patch centres tried.
        points: usize,
    },
    /// No anchor of the front view had valid depth: the step ran without motion tokens and
    /// predicts no trajectories.
    AnchorsWithoutDepth {
        /// Front view name.
        view: String,
        /// Anchors tried.
        anchors: usize,
    },
}

impl std::fmt::Display for StepWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::ViewWithoutDepth { view, points } => write!(
                f,
                "camera view `{view}` has no valid depth at any of its {points} patch centres: \
                 its tokens were left out of this step"
            ),
            Self::AnchorsWithoutDepth { view, anchors } => write!(
                f,
                "none of the {anchors} anchors of the front view `{view}` has valid depth: this \
                 step ran without motion tokens"
            ),
        }
    }
}

/// Wall-clock split of one step, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepTimings {
    /// Florence-2 on every view with the instruction.
    pub vlm_ms: f64,
    /// Trajectory encoder and the velocity-field evaluation(s) that give the motion latent.
    pub trajectory_ms: f64,
    /// Motion fusion, action sampling and (if enabled) joint-angle sampling.
    pub action_ms: f64,
    /// Fully denoising the 400 trajectories for display (not needed for the action).
    pub display_ms: f64,
    /// Whole step.
    pub total_ms: f64,
}

/// Output of [`crate::policy::GeomVla::step`].
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// The action chunk, `actions[arm][step]`.
    pub actions: Vec<Vec<ActionStep>>,
    /// GeomVLA-JA joint commands `[arm][step][joint]` in radians (waist … gripper), when the
    /// model has a joint-angle denoiser.
    pub joint_angles: Option<Vec<Vec<[f64; 7]>>>,
    /// Front-view anchors `q⁽⁰⁾` in the base frame (20×20 = 400 for the paper presets; empty
    /// without the trajectory denoiser).
    pub anchors: Vec<[f64; 3]>,
    /// Whether each anchor had valid depth (anchors without it take no part in the step).
    pub anchor_valid: Vec<bool>,
    /// Fully denoised anchor trajectories `[anchor][step]` (H future positions, base frame),
    /// one per anchor, empty for an anchor without valid depth; empty altogether without the
    /// trajectory denoiser or with `StepOptions::display_trajectories` off.
    pub trajectories: Vec<Vec<[f64; 3]>>,
    /// Lifted scene tokens of every view the step used (a view without depth has none).
    pub scene_tokens: Vec<SceneToken>,
    /// What the step had to work around (views left out for lack of depth).
    pub warnings: Vec<StepWarning>,
    /// Instruction token count fed to the VLM.
    pub text_tokens: usize,
    /// Which tokenizer produced them.
    pub tokenizer: String,
    /// Timing split.
    pub timings: StepTimings,
}

fn map_point(t: &Isometry3<f64>, p: &[f64; 3]) -> [f64; 3] {
    let q = t * Point3::new(p[0], p[1], p[2]);
    [q.x, q.y, q.z]
}

impl Prediction {
    /// Names of the camera views this step left out for lack of depth.
    pub fn dropped_views(&self) -> Vec<&str> {
        self.warnings
            .iter()
            .filter_map(|w| match w {
                StepWarning::ViewWithoutDepth { view, .. } => Some(view.as_str()),
                StepWarning::AnchorsWithoutDepth { .. } => None,
            })
            .collect()
    }

    /// Gripper-open probabilities of one arm's chunk (empty for an arm the model lacks).
    pub fn gripper_open(&self, arm: usize) -> Vec<f64> {
        self.actions
            .get(arm)
            .map_or_else(Vec::new, |a| a.iter().map(|s| s.gripper_open).collect())
    }

    /// Every position and pose re-expressed by `t_new_old` (joint angles are unchanged).
    pub fn map_frame(&self, t_new_old: &Isometry3<f64>) -> Prediction {
        let mut out = self.clone();
        for arm in &mut out.actions {
            for s in arm {
                s.ee_pose_base = t_new_old * s.ee_pose_base;
            }
        }
        for a in &mut out.anchors {
            *a = map_point(t_new_old, a);
        }
        for tr in &mut out.trajectories {
            for p in tr {
                *p = map_point(t_new_old, p);
            }
        }
        for s in &mut out.scene_tokens {
            s.position_base = map_point(t_new_old, &s.position_base);
        }
        out
    }
}
