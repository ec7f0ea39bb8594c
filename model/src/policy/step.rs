//! One policy query, [`GeomVla::step`]: the conditioning, the action chunk Euler-sampled by
//! the action denoiser (and the joint angles by the joint-angle denoiser), the trajectories
//! denoised for display, and the scene tokens for drawing.

use std::time::Instant;

use candle_core::{D, DType};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::condition::Conditioned;
use super::{
    ActionStep, GeomVla, PolicyError, Prediction, SceneToken, StepTimings, arbitrary_frame, ms,
    normal, transform_observation,
};
use crate::action::{ActionConditioning, ActionContext, VelocityOutput};
use crate::config::Ablation;
use crate::joint::{JOINT_SCALE, JOINTS_PER_ARM, JointConditioning};
use crate::observation::Observation;

/// Per-call options of [`GeomVla::step_with`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepOptions {
    /// Fully denoise the anchor trajectories for display (`Prediction::trajectories`). The
    /// action does not need them; on a CPU they cost about as much as ten trajectory-field
    /// evaluations, so a control loop without a viewer can turn this off.
    pub display_trajectories: bool,
}

impl Default for StepOptions {
    fn default() -> Self {
        Self {
            display_trajectories: true,
        }
    }
}

impl GeomVla {
    /// One policy query: the action chunk for `obs`, with everything needed to draw it.
    /// Deterministic for a fixed `seed` (all flow noise comes from `ChaCha8Rng(seed)`).
    pub fn step(&self, obs: &Observation, seed: u64) -> Result<Prediction, PolicyError> {
        self.step_with(obs, seed, StepOptions::default())
    }

    /// [`GeomVla::step`] with options; without display trajectories `trajectories` is empty
    /// (unless the ablation denoised them anyway) and the actions are unchanged.
    pub fn step_with(
        &self,
        obs: &Observation,
        seed: u64,
        options: StepOptions,
    ) -> Result<Prediction, PolicyError> {
        if let Ablation::ArbitraryFrame { translation, rpy } = self.cfg.ablation {
            self.check(obs)?;
            let t_arb_base = arbitrary_frame(translation, rpy);
            let moved = transform_observation(obs, &t_arb_base);
            return Ok(self
                .run(&moved, seed, options)?
                .map_frame(&t_arb_base.inverse()));
        }
        self.run(obs, seed, options)
    }

    fn run(
        &self,
        obs: &Observation,
        seed: u64,
        options: StepOptions,
    ) -> Result<Prediction, PolicyError> {
        self.check(obs)?;
        let start = Instant::now();
        let dev = &self.device;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut timings = StepTimings::default();

        let conditioned = self.condition(obs, &mut rng, &mut timings)?;
        let t2 = Instant::now();
        let attended = conditioned.attended(&conditioned.scene_mot)?;
        let Conditioned {
            scene_mot,
            language,
            proprio,
            stage,
            lifted,
            warnings,
            text_tokens: l,
            ..
        } = conditioned;
        let acfg = &self.cfg.action;
        let grid = self.florence.config().patch_grid();
        let actx = self.action.prepare(ActionConditioning {
            scene: &attended.scene,
            scene_positions: &attended.positions,
            scene_valid: Some(&attended.valid),
            language: &language,
            proprio: &proprio,
        })?;
        let noise = normal(&mut rng, &[1, acfg.tokens(), acfg.action_dim()], dev)?;
        let sample = self.action.sample(&noise, &actx, acfg.inference_steps)?;
        let values = sample
            .actions
            .squeeze(0)?
            .to_dtype(DType::F64)?
            .to_vec2::<f64>()?;
        let logits = sample
            .gripper_logit
            .squeeze(0)?
            .to_dtype(DType::F64)?
            .to_vec1::<f64>()?;
        let codec = acfg.codec();
        let h = acfg.horizon;
        let mut actions = Vec::with_capacity(acfg.arms);
        for (arm, p) in obs.proprio.iter().enumerate() {
            let rows = &values[arm * h..(arm + 1) * h];
            let poses = codec.decode(&p.ee_pose_base, rows);
            actions.push(
                poses
                    .into_iter()
                    .zip(&logits[arm * h..(arm + 1) * h])
                    .map(|(pose, &lg)| ActionStep {
                        ee_pose_base: pose,
                        gripper_open: 1.0 / (1.0 + (-lg).exp()),
                    })
                    .collect(),
            );
        }
        let joint_angles = match (&self.joint, &self.cfg.joint) {
            (Some(joint), Some(jcfg)) => {
                let jctx = joint.prepare(JointConditioning {
                    scene: &attended.scene,
                    scene_positions: &attended.positions,
                    scene_valid: Some(&attended.valid),
                    language: &language,
                    action: &self.one_step_action(sample.first, &actx)?,
                    proprio: &proprio,
                })?;
                let noise = normal(&mut rng, &[1, acfg.tokens(), JOINTS_PER_ARM], dev)?;
                let q = joint.sample(&noise, &jctx, jcfg.inference_steps)?;
                let q = (q.squeeze(0)? * JOINT_SCALE)?
                    .to_dtype(DType::F64)?
                    .to_vec2::<f64>()?;
                Some(
                    (0..acfg.arms)
                        .map(|arm| {
                            q[arm * h..(arm + 1) * h]
                                .iter()
                                .map(|r| std::array::from_fn(|j| r[j]))
                                .collect()
                        })
                        .collect(),
                )
            }
            _ => None,
        };
        timings.action_ms += ms(t2);

        // --- Fully denoised trajectories for display.
        let t3 = Instant::now();
        let (anchors, anchor_valid, trajectories) = match &stage {
            Some(st) => {
                let traj = self.trajectory.as_ref().expect("stage implies trajectory");
                let increments = match &st.increments {
                    Some(inc) => Some(inc.clone()),
                    None if options.display_trajectories => match &st.trace {
                        Some((context, noise)) => {
                            Some(traj.sample(noise, context, self.cfg.trajectory.flow_steps)?)
                        }
                        None => None,
                    },
                    None => None,
                };
                let tracks = match &increments {
                    Some(inc) => self.display_tracks(&obs.views[0], &st.anchors, &st.kept, inc)?,
                    None => Vec::new(),
                };
                let anchors = st
                    .anchors
                    .positions
                    .iter()
                    .map(|p| p.map(|v| v as f64))
                    .collect();
                (anchors, st.anchors.valid.clone(), tracks)
            }
            None => (Vec::new(), Vec::new(), Vec::new()),
        };
        timings.display_ms = ms(t3);

        let norms = scene_mot
            .sqr()?
            .sum(D::Minus1)?
            .sqrt()?
            .squeeze(0)?
            .to_dtype(DType::F64)?
            .to_vec1::<f64>()?;
        let mut scene_tokens = Vec::with_capacity(norms.len());
        for (slot, (view, g)) in lifted.iter().enumerate() {
            for (k, (p, &valid)) in g.positions.iter().zip(&g.valid).enumerate() {
                scene_tokens.push(SceneToken {
                    view: *view,
                    position_base: p.map(|v| v as f64),
                    feature_norm: norms[slot * grid * grid + k],
                    valid_depth: valid,
                });
            }
        }
        timings.total_ms = ms(start);
        Ok(Prediction {
            actions,
            joint_angles,
            anchors,
            anchor_valid,
            trajectories,
            scene_tokens,
            warnings,
            text_tokens: l,
            tokenizer: self.tokenizer.describe().to_string(),
            timings,
        })
    }

    /// What the joint-angle denoiser reads of the action denoiser: the features of its first
    /// velocity evaluation `v(x₀, τ = 0)` on the action noise `x₀`, placed at the metric
    /// positions of the one-step estimate `x₀ + v` of the chunk (the noise positions
    /// themselves say nothing about where the arm goes).
    pub(super) fn one_step_action(
        &self,
        first: VelocityOutput,
        actx: &ActionContext,
    ) -> Result<VelocityOutput, PolicyError> {
        let positions = self.action.token_positions(&first.estimate, actx)?;
        Ok(VelocityOutput { positions, ..first })
    }
}
