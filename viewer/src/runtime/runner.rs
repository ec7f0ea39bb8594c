//! A checkpoint loaded for debugging: queries it on a debug frame and turns its prediction
//! into the frame's [`PolicyFrame`] (world frame, trajectories as anchor + H points).

use std::path::{Path, PathBuf};

use candle_core::Device;
use geomvla_model::checkpoint::{self, Checkpoint};
use geomvla_model::observation::Observation;
use geomvla_model::policy::{Prediction, StepOptions};
use geomvla_recorder::station::StationConfig;

use super::policy_input::{PolicyInput, observation, observation_from};
use crate::action_error::action_error;
use crate::debug_frame::{
    AlternativePrediction, DebugFrame, EePathStep, PolicyFrame, StageTimings,
};
use crate::error::ViewerError;

/// A GeomVLA checkpoint on the CPU.
pub struct PolicyRunner {
    checkpoint: Checkpoint,
    options: StepOptions,
}

fn f32x3(p: &[f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

impl PolicyRunner {
    /// Loads a checkpoint directory (as written by `geomvla model init` or training).
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, ViewerError> {
        Ok(Self::from_checkpoint(checkpoint::load(
            dir.as_ref(),
            &Device::Cpu,
        )?))
    }

    /// Wraps an already loaded checkpoint.
    pub fn from_checkpoint(checkpoint: Checkpoint) -> Self {
        Self {
            checkpoint,
            options: StepOptions::default(),
        }
    }

    /// Whether queries fully denoise the anchor trajectories for display (default on). A
    /// closed loop nobody watches turns this off: the actions do not depend on it.
    pub fn with_display_trajectories(mut self, display: bool) -> Self {
        self.options.display_trajectories = display;
        self
    }

    /// The checkpoint.
    pub fn checkpoint(&self) -> &Checkpoint {
        &self.checkpoint
    }

    /// The checkpoint directory.
    pub fn dir(&self) -> &PathBuf {
        &self.checkpoint.dir
    }

    /// Whether the weights were trained (random-initialised ones are not).
    pub fn trained(&self) -> bool {
        self.checkpoint.trained
    }

    /// Whether the policy reads the task objects' poses (the privileged-state diagnostic,
    /// `GeomVlaConfig::privileged_objects`): its frames need [`DebugFrame::objects`].
    pub fn reads_objects(&self) -> bool {
        self.checkpoint.config.privileged_objects > 0
    }

    /// Steps of the predicted action chunk.
    pub fn horizon(&self) -> usize {
        self.checkpoint.config.action.horizon
    }

    /// One policy query on `frame`, with flow noise from `seed`.
    pub fn query(
        &self,
        frame: &DebugFrame,
        station: &StationConfig,
        seed: u64,
    ) -> Result<(Prediction, PolicyFrame), ViewerError> {
        let cfg = &self.checkpoint.config;
        let obs = observation(frame, station, &cfg.views, cfg.action.arms)
            .map_err(|m| self.policy_err(m))?;
        self.query_observation(&obs, seed)
    }

    /// One policy query on camera frames and arm joints as the robot gives them (no debug
    /// frame needed), with flow noise from `seed`.
    pub fn query_input(
        &self,
        input: PolicyInput<'_>,
        station: &StationConfig,
        seed: u64,
    ) -> Result<(Prediction, PolicyFrame), ViewerError> {
        let cfg = &self.checkpoint.config;
        let obs = observation_from(input, station, &cfg.views, cfg.action.arms)
            .map_err(|m| self.policy_err(m))?;
        self.query_observation(&obs, seed)
    }

    fn policy_err(&self, message: String) -> ViewerError {
        ViewerError::Policy {
            checkpoint: self.checkpoint.dir.clone(),
            message,
        }
    }

    fn query_observation(
        &self,
        obs: &Observation,
        seed: u64,
    ) -> Result<(Prediction, PolicyFrame), ViewerError> {
        let policy_err = |message: String| self.policy_err(message);
        let prediction = self
            .checkpoint
            .model
            .step_with(obs, seed, self.options)
            .map_err(|e| policy_err(e.to_string()))?;
        let policy = self.policy_frame(&prediction);
        Ok((prediction, policy))
    }

    /// Queries the policy and stores its prediction, and its error against the recorded
    /// future when the frame has one, in `frame`.
    pub fn annotate(
        &self,
        frame: &mut DebugFrame,
        station: &StationConfig,
        seed: u64,
    ) -> Result<Prediction, ViewerError> {
        let (prediction, policy) = self.query(frame, station, seed)?;
        frame.action_error = action_error(&policy.actions, &frame.recorded_future);
        frame.prediction = Some(policy);
        Ok(prediction)
    }

    /// Asks the policy again on `frame`: once per seed of `seeds` with the frame's
    /// instruction and, given `instruction`, once with that text and seed. The answers
    /// replace the frame's alternatives.
    pub fn annotate_alternatives(
        &self,
        frame: &mut DebugFrame,
        station: &StationConfig,
        seeds: &[u64],
        instruction: Option<(&str, u64)>,
    ) -> Result<(), ViewerError> {
        let cfg = &self.checkpoint.config;
        let mut obs = observation(frame, station, &cfg.views, cfg.action.arms)
            .map_err(|m| self.policy_err(m))?;
        let mut alternatives = Vec::new();
        for &seed in seeds {
            let (_, prediction) = self.query_observation(&obs, seed)?;
            alternatives.push(AlternativePrediction {
                seed,
                instruction: None,
                checkpoint: None,
                prediction,
            });
        }
        if let Some((text, seed)) = instruction {
            obs.instruction = text.to_string();
            let (_, prediction) = self.query_observation(&obs, seed)?;
            alternatives.push(AlternativePrediction {
                seed,
                instruction: Some(text.to_string()),
                checkpoint: None,
                prediction,
            });
        }
        frame.alternatives = alternatives;
        Ok(())
    }

    /// The drawable form of a prediction (the model's base frame is the world frame).
    pub fn policy_frame(&self, p: &Prediction) -> PolicyFrame {
        let trajectories = p
            .trajectories
            .iter()
            .zip(&p.anchors)
            .map(|(t, a)| {
                if t.is_empty() {
                    Vec::new()
                } else {
                    std::iter::once(a).chain(t).map(f32x3).collect()
                }
            })
            .collect();
        let used_tokens = || p.scene_tokens.iter().filter(|t| t.valid_depth);
        PolicyFrame {
            anchors: p.anchors.iter().map(f32x3).collect(),
            anchor_valid: p.anchor_valid.clone(),
            trajectories,
            // Tokens without valid depth sit at a made-up depth and take no part in the
            // step: they are not drawn.
            tokens: used_tokens().map(|t| f32x3(&t.position_base)).collect(),
            token_norms: used_tokens().map(|t| t.feature_norm as f32).collect(),
            actions: p
                .actions
                .iter()
                .map(|arm| {
                    arm.iter()
                        .map(|s| EePathStep {
                            pose: s.ee_pose_base,
                            gripper_open: s.gripper_open,
                        })
                        .collect()
                })
                .collect(),
            trained: self.checkpoint.trained,
            timings: StageTimings {
                vlm_ms: p.timings.vlm_ms,
                trajectory_ms: p.timings.trajectory_ms,
                action_ms: p.timings.action_ms,
                display_ms: p.timings.display_ms,
                total_ms: p.timings.total_ms,
            },
            warnings: p.warnings.iter().map(ToString::to_string).collect(),
        }
    }
}
