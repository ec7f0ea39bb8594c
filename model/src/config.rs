//! `GeomVlaConfig`: every hyper-parameter of the full policy, with the paper's presets.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::action::{ActionConfig, ActionMode, ActionNormalizer, BOUNDS_MARGIN_M, FlowPrediction};
use crate::florence2::Florence2Config;
use crate::joint::JointConfig;
use crate::rope3d::RopeBand;
use crate::rotation::RotationFormat;
use crate::trajectory::TrajectoryConfig;

/// Names accepted by [`GeomVlaConfig::preset`].
pub const PRESETS: [&str; 6] = ["calvin", "libero", "robotwin", "real_world", "sim", "tiny"];

/// Configuration errors.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// `preset(name)` with a name that is not a preset.
    #[error("unknown model preset `{name}`; valid presets: {}", PRESETS.join(", "))]
    UnknownPreset {
        /// The name asked for.
        name: String,
    },
    /// A value is out of range or inconsistent.
    #[error("invalid model configuration: {0}")]
    Invalid(String),
}

/// The ablation variants of the paper's Table (ablation descriptions).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "variant", rename_all = "snake_case")]
pub enum Ablation {
    /// Full GeomVLA: one trajectory-field evaluation at `τ = 0` gives the motion latent.
    Full,
    /// No trajectory denoiser: the action denoiser attends to the lifted scene tokens.
    WithoutMotion,
    /// Motion tokens from the fully denoised 3D trajectory (a learned trace embedding).
    DenoisedTrace,
    /// Motion tokens from the decoder latent after full denoising (evaluated at `τ = 1`).
    DenoisedLatent,
    /// Motion latent read at flow time `tau` (one Euler step from noise) instead of `τ = 0`.
    PartialDenoising {
        /// Flow time at which the latent is read (paper: 0.1).
        tau: f64,
    },
    /// Motion tokens from the trajectory encoder's point features only (no velocity field).
    EncoderOnly,
    /// Scene, motion and action expressed in a shared arbitrary rigid frame
    /// `T_arb_base = (translation, roll-pitch-yaw)` instead of the robot base frame.
    ArbitraryFrame {
        /// Translation of `T_arb_base`, metres.
        translation: [f64; 3],
        /// Extrinsic x-y-z Euler angles of `T_arb_base`, radians.
        rpy: [f64; 3],
    },
    /// Motion tokens placed at image-space positions `(u, v, depth)` of the anchors instead of
    /// their metric base-frame positions.
    ImageSpaceMotion,
}

impl Ablation {
    /// Partial denoising at the paper's `τ = 0.1`.
    pub const PARTIAL_DENOISING: Ablation = Ablation::PartialDenoising { tau: 0.1 };
    /// The arbitrary frame used unless one is configured: 0.3 m / −0.2 m / 0.5 m and
    /// (0.4, −0.3, 1.2) rad.
    pub const ARBITRARY_FRAME: Ablation = Ablation::ArbitraryFrame {
        translation: [0.3, -0.2, 0.5],
        rpy: [0.4, -0.3, 1.2],
    };

    /// Every variant with its default parameters.
    pub fn all() -> [Ablation; 8] {
        [
            Ablation::Full,
            Ablation::WithoutMotion,
            Ablation::DenoisedTrace,
            Ablation::DenoisedLatent,
            Ablation::PARTIAL_DENOISING,
            Ablation::EncoderOnly,
            Ablation::ARBITRARY_FRAME,
            Ablation::ImageSpaceMotion,
        ]
    }

    /// snake_case name (as in config.json).
    pub fn name(&self) -> &'static str {
        match self {
            Ablation::Full => "full",
            Ablation::WithoutMotion => "without_motion",
            Ablation::DenoisedTrace => "denoised_trace",
            Ablation::DenoisedLatent => "denoised_latent",
            Ablation::PartialDenoising { .. } => "partial_denoising",
            Ablation::EncoderOnly => "encoder_only",
            Ablation::ArbitraryFrame { .. } => "arbitrary_frame",
            Ablation::ImageSpaceMotion => "image_space_motion",
        }
    }

    /// Parses a name from [`Ablation::name`] (default parameters).
    pub fn from_name(name: &str) -> Result<Ablation, ConfigError> {
        Ablation::all()
            .into_iter()
            .find(|a| a.name() == name)
            .ok_or_else(|| {
                let valid: Vec<&str> = Ablation::all().iter().map(|a| a.name()).collect();
                ConfigError::Invalid(format!(
                    "unknown ablation `{name}`; valid: {}",
                    valid.join(", ")
                ))
            })
    }

    /// Whether this variant runs the 3D scene trajectory denoiser at all.
    pub fn uses_trajectory(&self) -> bool {
        !matches!(self, Ablation::WithoutMotion)
    }
}

/// The whole GeomVLA policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeomVlaConfig {
    /// Preset this configuration came from (free text for custom ones).
    pub preset: String,
    /// Expected camera views, in order; the first is the front view that carries the anchors.
    pub views: Vec<String>,
    /// The Florence-2 encoder.
    pub florence2: Florence2Config,
    /// The 3D scene trajectory denoiser.
    pub trajectory: TrajectoryConfig,
    /// The 3D action denoiser.
    pub action: ActionConfig,
    /// The joint-angle denoiser of GeomVLA-JA (`None`: end-effector control only).
    pub joint: Option<JointConfig>,
    /// Attention heads of the motion→scene fusion.
    pub motion_heads: usize,
    /// Ablation variant.
    pub ablation: Ablation,
    /// Privileged-state diagnostic (not in the paper; 0 in every preset): the action denoiser
    /// also attends to one token per task object, placed at the object's exact base-frame
    /// centre and carrying its slot and heading ([`crate::policy`]'s object tokens), read
    /// from [`crate::observation::Observation::objects`]. It tells perception from control:
    /// a policy that stacks with the answer given has a perception problem. The value is
    /// the number of object slots.
    #[serde(default)]
    pub privileged_objects: usize,
}

/// Widened default translation bounds for absolute actions in an arm base frame (x forward,
/// y left, z up): the reach of a ViperX/Franka-size arm in front of its base, used until a
/// training set provides its own bounds.
fn default_bounds() -> ActionNormalizer {
    let m = BOUNDS_MARGIN_M;
    ActionNormalizer::new([-0.1 - m, -0.6 - m, -0.2 - m], [0.8 + m, 0.6 + m, 0.7 + m])
}

fn action(hidden: usize, horizon: usize, rotation: RotationFormat, arms: usize) -> ActionConfig {
    ActionConfig {
        hidden_dim: hidden,
        layers: 16,
        heads: 16,
        ffn_dim: 4 * hidden,
        horizon,
        arms,
        rotation,
        mode: ActionMode::Absolute,
        normalizer: default_bounds(),
        inference_steps: 10,
        prediction: FlowPrediction::Velocity,
        rope: RopeBand::default(),
        proprio_normalised: false,
        context_positions: false,
    }
}

impl GeomVlaConfig {
    /// A preset by name: `calvin`, `libero`, `robotwin`, `real_world`, `sim` or `tiny`.
    ///
    /// `sim` is the simulated station's policy, sized to train on a 2-core CPU within an hour
    /// while keeping the paper's geometry (20×20 anchors, H = 15): the front and wrist views,
    /// the tiny Florence-2's widths at 384 px ([`Florence2Config::sim`], 12×12 patches per
    /// view), a 48-wide trajectory denoiser and a 64-wide, 4-block action denoiser predicting
    /// 16 control steps (0.32 s at 50 Hz) relative to the current pose.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let views = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let (views, trajectory, action, florence2) = match name {
            "calvin" => (
                views(&["static", "gripper"]),
                TrajectoryConfig::calvin(),
                action(960, 10, RotationFormat::Euler, 1),
                Florence2Config::base(),
            ),
            "libero" => (
                views(&["agentview", "wrist"]),
                TrajectoryConfig::libero(),
                action(912, 10, RotationFormat::AxisAngle, 1),
                Florence2Config::base(),
            ),
            "robotwin" => (
                views(&["head", "left_wrist", "right_wrist"]),
                TrajectoryConfig::robotwin(),
                action(912, 16, RotationFormat::SixD, 2),
                Florence2Config::base(),
            ),
            "real_world" => (
                views(&["cam_high", "cam_low", "cam_wrist"]),
                TrajectoryConfig::real_world(),
                action(256, 8, RotationFormat::SixD, 1),
                Florence2Config::base(),
            ),
            "sim" => (
                views(&["front", "wrist"]),
                TrajectoryConfig::sim(),
                ActionConfig {
                    hidden_dim: 64,
                    layers: 4,
                    heads: 4,
                    ffn_dim: 128,
                    horizon: 16,
                    arms: 1,
                    rotation: RotationFormat::SixD,
                    mode: ActionMode::CurrentRelative,
                    normalizer: ActionNormalizer::new([-0.1; 3], [0.1; 3]),
                    inference_steps: 5,
                    prediction: FlowPrediction::Data,
                    rope: RopeBand::TABLETOP,
                    proprio_normalised: true,
                    context_positions: false,
                },
                Florence2Config::sim(),
            ),
            "tiny" => (
                views(&["front", "wrist"]),
                TrajectoryConfig::tiny(),
                ActionConfig {
                    hidden_dim: 48,
                    layers: 2,
                    heads: 4,
                    ffn_dim: 96,
                    horizon: 4,
                    arms: 1,
                    rotation: RotationFormat::SixD,
                    mode: ActionMode::Absolute,
                    normalizer: default_bounds(),
                    inference_steps: 3,
                    prediction: FlowPrediction::Velocity,
                    rope: RopeBand::default(),
                    proprio_normalised: false,
                    context_positions: false,
                },
                Florence2Config::tiny(),
            ),
            _ => {
                return Err(ConfigError::UnknownPreset {
                    name: name.to_string(),
                });
            }
        };
        let motion_heads = if matches!(name, "tiny" | "sim") {
            4
        } else {
            16
        };
        Ok(Self {
            preset: name.to_string(),
            views,
            florence2,
            trajectory,
            action,
            joint: None,
            motion_heads,
            ablation: Ablation::Full,
            privileged_objects: 0,
        })
    }

    /// The same configuration with the joint-angle denoiser (GeomVLA-JA) enabled: as wide as
    /// the action denoiser, 4 blocks.
    pub fn with_joint_angles(mut self) -> Self {
        let a = &self.action;
        self.joint = Some(JointConfig {
            hidden_dim: a.hidden_dim,
            layers: if self.preset == "tiny" { 1 } else { 4 },
            heads: a.heads,
            ffn_dim: a.ffn_dim,
            inference_steps: a.inference_steps,
        });
        self
    }

    /// The same configuration with `slots` privileged object tokens
    /// ([`GeomVlaConfig::privileged_objects`]).
    pub fn with_privileged_objects(mut self, slots: usize) -> Self {
        self.privileged_objects = slots;
        self
    }

    /// The same configuration for another ablation variant.
    pub fn with_ablation(mut self, ablation: Ablation) -> Self {
        self.ablation = ablation;
        self
    }

    /// Checks cross-module consistency.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.views.is_empty() {
            return bad("at least one camera view is required".into());
        }
        self.florence2
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("florence2: {e}")))?;
        self.trajectory
            .validate()
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
        self.action
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("action: {e}")))?;
        let d = self.florence2.hidden_size();
        if self.motion_heads == 0
            || !d.is_multiple_of(self.motion_heads)
            || d / self.motion_heads < 6
        {
            return bad(format!(
                "motion_heads {} must split the VLM width {d} into heads of at least 6",
                self.motion_heads
            ));
        }
        if let Ablation::PartialDenoising { tau } = self.ablation
            && !(0.0..1.0).contains(&tau)
        {
            return bad(format!("partial denoising tau {tau} must lie in [0, 1)"));
        }
        Ok(())
    }

    /// Parses a JSON configuration.
    pub fn from_json(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = serde_json::from_str(text)
            .map_err(|e| ConfigError::Invalid(format!("config JSON: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Serialises to pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("GeomVlaConfig serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_match_the_paper_table_and_round_trip_through_json() {
        let expect = [
            ("calvin", 960, 10, RotationFormat::Euler, 1),
            ("libero", 912, 10, RotationFormat::AxisAngle, 1),
            ("robotwin", 912, 16, RotationFormat::SixD, 2),
            ("real_world", 256, 8, RotationFormat::SixD, 1),
        ];
        for (name, hidden, horizon, rot, arms) in expect {
            let c = GeomVlaConfig::preset(name).unwrap();
            assert_eq!(c.action.hidden_dim, hidden);
            assert_eq!((c.action.layers, c.action.heads), (16, 16));
            assert_eq!(c.action.horizon, horizon);
            assert_eq!(c.action.rotation, rot);
            assert_eq!(c.action.arms, arms);
            c.validate().unwrap();
            let back = GeomVlaConfig::from_json(&c.to_json()).unwrap();
            assert_eq!(back, c);
        }
        let tiny = GeomVlaConfig::preset("tiny").unwrap().with_joint_angles();
        for a in Ablation::all() {
            let c = tiny.clone().with_ablation(a);
            assert_eq!(GeomVlaConfig::from_json(&c.to_json()).unwrap(), c);
            assert_eq!(Ablation::from_name(a.name()).unwrap(), a);
        }
    }

    #[test]
    fn unknown_preset_lists_the_valid_ones() {
        let err = GeomVlaConfig::preset("franka").unwrap_err().to_string();
        assert!(err.contains("`franka`"), "{err}");
        for p in PRESETS {
            assert!(err.contains(p), "{err}");
        }
        let err = Ablation::from_name("nope").unwrap_err().to_string();
        assert!(err.contains("encoder_only"), "{err}");
    }
}
