//! The options of a training run: the two stages (and which variables each trains) and the
//! run's hyper-parameters.

use serde::{Deserialize, Serialize};

use super::error::TrainError;
use super::schedule::LrSchedule;

/// The paper's two training stages, and the semantic stage before them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Stage one: the 3D scene trajectory denoiser with the motion-weighted flow loss.
    #[serde(rename = "traj")]
    Trajectory,
    /// Stage two: action denoiser + trajectory denoiser + VLM with the action loss only.
    Policy,
    /// Not in the paper: Florence-2 and a patch classifier with the semantic loss on the
    /// simulator's body-id images ([`crate::semantic`]), a stand-in for the pretrained weights
    /// this machine lacks. With the VLM frozen only the classifier trains (a linear probe).
    Semantic,
}

impl Stage {
    /// `traj` or `policy`.
    pub fn name(&self) -> &'static str {
        match self {
            Stage::Trajectory => "traj",
            Stage::Policy => "policy",
            Stage::Semantic => "semantic",
        }
    }

    /// Whether variable `name` is trained in this stage under `options`.
    pub(super) fn trains(&self, name: &str, options: &TrainOptions) -> bool {
        let frozen_vision_stages = options.frozen_vision_stages;
        if options.freeze_vlm && name.starts_with("florence2.") {
            return false;
        }
        if options.frozen_trajectory && name.starts_with("trajectory.") {
            return false;
        }
        let fixed_stage = ["convs", "blocks"].iter().any(|part| {
            name.strip_prefix(&format!("florence2.vision_tower.{part}."))
                .and_then(|rest| rest.split('.').next()?.parse::<usize>().ok())
                .is_some_and(|stage| stage < frozen_vision_stages)
        });
        if fixed_stage {
            return false;
        }
        match self {
            Stage::Trajectory => name.starts_with("trajectory.") || name.starts_with("florence2."),
            Stage::Policy => true,
            Stage::Semantic => name.starts_with("florence2.") || name.starts_with("semantic."),
        }
    }
}

/// Hyper-parameters of one training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Which stage.
    pub stage: Stage,
    /// Optimiser steps of the whole run.
    pub steps: usize,
    /// Samples per micro-batch.
    pub batch_size: usize,
    /// Micro-batches per optimiser step.
    pub grad_accum: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Linear warm-up steps.
    pub warmup: usize,
    /// Final learning rate of the cosine decay, as a fraction of `lr`.
    pub lr_floor: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Global gradient-norm bound (0: no clipping).
    pub clip_norm: f64,
    /// Seed of batch order, flow noise and flow times.
    pub seed: u64,
    /// Save a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Keep Florence-2 fixed (the paper does with its pretrained weights).
    pub freeze_vlm: bool,
    /// Standard deviation (metres, per axis) of Gaussian noise added to each stage-two
    /// sample's proprioceptive end-effector position, drawn afresh every step; the
    /// demonstrated chunk keeps its recorded poses, so the policy learns to steer back to
    /// them from a pose a little off the demonstration. 0 (the default): none.
    #[serde(default)]
    pub proprio_noise_m: f64,
    /// With the VLM trained, DaViT's first this many stages stay fixed and their output is
    /// computed once per image (`GeomVla::with_frozen_vision_stages`); the later stages,
    /// projector and encoder train. 0 (the default): all of Florence-2 trains.
    #[serde(default)]
    pub frozen_vision_stages: usize,
    /// Stage two only: keep the trajectory denoiser as stage one left it
    /// (`GeomVla::with_frozen_trajectory`; a deviation from the paper, which trains it on with
    /// the action loss), so its predictions keep stage one's accuracy and, with the VLM
    /// frozen, each sample's motion stage is computed once. The motion fusion and the action
    /// denoiser train. `false` (the default): the paper's stage two.
    #[serde(default)]
    pub frozen_trajectory: bool,
    /// Stage two only: Gaussian noise of this standard deviation, relative to each scene
    /// token's own spread over its channels, added to the scene tokens the action denoiser
    /// reads, drawn afresh every step (`GeomVla::with_feature_noise`). It keeps the policy
    /// from keying its chunk on feature details a camera's noise or JPEG changes. 0 (the
    /// default): none.
    #[serde(default)]
    pub feature_noise: f64,
}

impl TrainOptions {
    /// Samples each optimiser step sees.
    pub fn samples_per_step(&self) -> usize {
        self.batch_size * self.grad_accum
    }

    /// The learning-rate schedule of the run.
    pub fn schedule(&self) -> LrSchedule {
        LrSchedule {
            peak: self.lr,
            warmup: self.warmup,
            total: self.steps,
            floor: self.lr_floor,
        }
    }

    pub(super) fn validate(&self) -> Result<(), TrainError> {
        if self.steps == 0 || self.batch_size == 0 || self.grad_accum == 0 {
            return Err(TrainError::Options(
                "steps, batch size and gradient accumulation must be positive".into(),
            ));
        }
        if !(self.proprio_noise_m.is_finite() && self.proprio_noise_m >= 0.0) {
            return Err(TrainError::Options(format!(
                "proprioception noise {} m must be zero or positive",
                self.proprio_noise_m
            )));
        }
        if !(self.feature_noise.is_finite() && self.feature_noise >= 0.0) {
            return Err(TrainError::Options(format!(
                "feature noise {} must be zero or positive",
                self.feature_noise
            )));
        }
        if self.frozen_trajectory && self.stage != Stage::Policy {
            return Err(TrainError::Options(format!(
                "a frozen trajectory denoiser is for stage two, not the `{}` stage",
                self.stage.name()
            )));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(TrainError::Options(format!(
                "learning rate {} must be positive",
                self.lr
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(stage: Stage, freeze_vlm: bool, frozen_vision_stages: usize) -> TrainOptions {
        TrainOptions {
            stage,
            steps: 1,
            batch_size: 1,
            grad_accum: 1,
            lr: 1e-3,
            warmup: 0,
            lr_floor: 0.1,
            weight_decay: 0.0,
            clip_norm: 0.0,
            seed: 0,
            checkpoint_every: 0,
            freeze_vlm,
            proprio_noise_m: 0.0,
            frozen_vision_stages,
            frozen_trajectory: false,
            feature_noise: 0.0,
        }
    }

    #[test]
    fn fixed_vision_stages_leave_only_the_later_ones_and_the_rest_trained() {
        let p = Stage::Policy;
        let o = |freeze_vlm, stages| options(p, freeze_vlm, stages);
        for (name, fixed) in [
            ("florence2.vision_tower.convs.0.proj.weight", true),
            (
                "florence2.vision_tower.blocks.1.0.spatial_block.ffn.fc1.weight",
                true,
            ),
            ("florence2.vision_tower.convs.2.proj.weight", false),
            (
                "florence2.vision_tower.blocks.12.0.spatial_block.ffn.fc1.weight",
                false,
            ),
            ("florence2.image_projection", false),
            (
                "florence2.language_model.model.encoder.layers.0.fc1.weight",
                false,
            ),
            ("action.head.weight", false),
        ] {
            assert_eq!(p.trains(name, &o(false, 2)), !fixed, "{name}");
            assert!(p.trains(name, &o(false, 0)), "{name}");
        }
        assert!(!p.trains("florence2.image_projection", &o(true, 0)));
        let traj = options(Stage::Trajectory, false, 2);
        assert!(!Stage::Trajectory.trains("action.head.weight", &traj));
    }

    #[test]
    fn a_frozen_trajectory_denoiser_leaves_the_motion_fusion_and_action_denoiser_trained() {
        let frozen = TrainOptions {
            frozen_trajectory: true,
            ..options(Stage::Policy, true, 0)
        };
        let p = Stage::Policy;
        assert!(!p.trains("trajectory.decoder.0.attn.q.weight", &frozen));
        assert!(p.trains("motion.pool_k.weight", &frozen));
        assert!(p.trains("action.head.weight", &frozen));
        assert!(!p.trains("florence2.image_projection", &frozen));
        assert!(p.trains("trajectory.decoder.0.attn.q.weight", &options(p, true, 0)));
        // Stage one trains it: freezing it there is refused.
        let e = TrainOptions {
            frozen_trajectory: true,
            ..options(Stage::Trajectory, true, 0)
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("stage two"), "{e}");
    }

    #[test]
    fn the_semantic_stage_trains_florence2_and_its_classifier_only() {
        let s = Stage::Semantic;
        let trained = options(s, false, 1);
        assert!(s.trains("semantic.weight", &trained));
        assert!(s.trains("florence2.image_projection", &trained));
        assert!(!s.trains("florence2.vision_tower.convs.0.proj.weight", &trained));
        assert!(!s.trains("action.head.weight", &trained));
        assert!(!s.trains("trajectory.decoder.0.attn.q.weight", &trained));
        // Frozen VLM: the classifier alone, a linear probe of the tokens.
        let probe = options(s, true, 0);
        assert!(s.trains("semantic.bias", &probe));
        assert!(!s.trains("florence2.image_projection", &probe));
    }
}
