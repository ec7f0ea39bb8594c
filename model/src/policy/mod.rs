//! `GeomVla`: the whole policy, one [`GeomVla::step`] per policy query.
//!
//! Per step: Florence-2 encodes every view together with the instruction; the patch tokens are
//! lifted into the base frame with depth and calibration; the front view's 20×20 anchor grid is
//! lifted; the 3D scene trajectory denoiser is evaluated once at `τ = 0` on seeded noise (or as
//! the ablation says) and its decoder features become motion tokens fused into the scene
//! tokens; the 3D action denoiser Euler-samples the action chunk. The trajectories shown to the
//! user are fully denoised separately (`display_ms`).

mod content_cache;
mod feature_cache;
mod params;
mod pixel_cache;
mod prediction;
mod stage;
mod stem_cache;
mod text;
mod training;
mod trajectory_cache;

pub use feature_cache::FeatureCache;
pub use pixel_cache::PixelCache;
pub use stem_cache::StemCache;

use std::sync::Arc;
use std::time::Instant;

use candle_core::{D, DType, Device, Tensor};
use candle_nn::VarBuilder;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use thiserror::Error;

pub use params::parameter_counts;
pub use prediction::{ActionStep, Prediction, SceneToken, StepTimings, StepWarning};
pub use text::TextTokenizer;
pub use training::ActionTarget;

use crate::action::{
    ActionConditioning, ActionContext, ActionDenoiser, PROPRIO_DIM, VelocityOutput,
    proprio_features,
};
use crate::config::{Ablation, ConfigError, GeomVlaConfig};
use crate::error::ModelError;
use crate::florence2::{Florence2Encoder, preprocess_image};
use crate::joint::{JOINT_SCALE, JOINTS_PER_ARM, JointConditioning, JointDenoiser};
use crate::lifting::{LiftedGrid, lift_grid};
use crate::motion::MotionFusion;
use crate::observation::{CameraView, Observation};
use crate::trajectory::TrajectoryDenoiser;
use stage::{MotionStage, TrajectoryStage};
use trajectory_cache::TrajectoryCache;

/// Errors of building or running the policy.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// The observation has another number of camera views than the model was built for.
    #[error("observation has {got} camera views, the `{preset}` model expects {expected}: {names}")]
    ViewCount {
        /// Views in the observation.
        got: usize,
        /// Views the model expects.
        expected: usize,
        /// Expected names, in order (the first is the front view).
        names: String,
        /// Preset name.
        preset: String,
    },
    /// The observation has another number of arms than the model controls.
    #[error(
        "observation has proprioception for {got} arms, the `{preset}` model controls {expected}"
    )]
    ArmCount {
        /// Arms in the observation.
        got: usize,
        /// Arms the model controls.
        expected: usize,
        /// Preset name.
        preset: String,
    },
    /// An image is too small for the patch or anchor grid.
    #[error(
        "camera view `{view}` is {width}x{height} pixels, smaller than the {grid}x{grid} grid it is lifted on"
    )]
    ImageTooSmall {
        /// View name.
        view: String,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
        /// Grid side.
        grid: usize,
    },
    /// No camera view has valid depth: there is no 3D token to act on.
    #[error("no camera view has valid depth ({views}): the step has no 3D token to act on")]
    NoDepth {
        /// The views, comma-separated.
        views: String,
    },
    /// A training target does not match the model's arms or horizon.
    #[error("action target: {0}")]
    Target(String),
    /// The observation is invalid (buffers, calibration, poses).
    #[error(transparent)]
    Observation(#[from] ModelError),
    /// The instruction cannot be tokenised.
    #[error("instruction: {0}")]
    Tokenizer(String),
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A tensor operation failed (or a weight is missing / mis-shaped).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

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

/// The GeomVLA policy.
#[derive(Clone, Debug)]
pub struct GeomVla {
    cfg: GeomVlaConfig,
    device: Device,
    florence: Florence2Encoder,
    trajectory: Option<TrajectoryDenoiser>,
    motion: Option<MotionFusion>,
    action: ActionDenoiser,
    joint: Option<JointDenoiser>,
    tokenizer: TextTokenizer,
    frozen_vlm: bool,
    /// With a trained VLM, DaViT stages `0..frozen_vision_stages` are fixed and their output
    /// kept per image by `stem_cache`.
    frozen_vision_stages: usize,
    stem_cache: Option<Arc<StemCache>>,
    pixel_cache: Option<Arc<PixelCache>>,
    feature_cache: Option<Arc<FeatureCache>>,
    /// Stage one's trajectory denoiser kept fixed in stage two; its part of the motion stage
    /// kept per observation by `trajectory_cache` when the VLM is frozen too.
    frozen_trajectory: bool,
    trajectory_cache: Option<Arc<TrajectoryCache<TrajectoryStage>>>,
}

/// Seeded standard-normal tensor (f32) drawn from `rng` in row-major order.
fn normal(rng: &mut ChaCha8Rng, dims: &[usize], device: &Device) -> candle_core::Result<Tensor> {
    let n: usize = dims.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    Tensor::from_vec(v, dims, device)
}

/// `T_arb_base` of the arbitrary-frame ablation.
pub fn arbitrary_frame(translation: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(translation[0], translation[1], translation[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// The observation with every camera extrinsic and end-effector pose re-expressed by `t`.
pub fn transform_observation(obs: &Observation, t: &Isometry3<f64>) -> Observation {
    let mut out = obs.clone();
    for v in &mut out.views {
        v.t_base_cam = t * v.t_base_cam;
    }
    for a in &mut out.proprio {
        a.ee_pose_base = t * a.ee_pose_base;
    }
    out
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn points_tensor(points: &[[f32; 3]], device: &Device) -> candle_core::Result<Tensor> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (1, points.len(), 3), device)
}

/// What Florence-2 gives one observation.
#[derive(Clone, Debug)]
pub(super) struct VlmFeatures {
    /// Patch tokens `(V', P, D)` of the encoded views, the front view first.
    pub(super) patches: Tensor,
    /// The front view's pooled token `(1, 1, D)`.
    pub(super) pooled_front: Tensor,
    /// Language tokens `(1, L, D)`.
    pub(super) language: Tensor,
    /// `L`.
    pub(super) text_tokens: usize,
}

/// The action denoiser's conditioning for one observation.
struct Conditioned {
    scene_mot: Tensor,
    scene_positions: Tensor,
    /// `(1, Ns)`: 1 where the scene token has valid depth.
    scene_valid: Tensor,
    language: Tensor,
    proprio: Tensor,
    stage: Option<MotionStage>,
    /// The views whose tokens the step used: `(view index, lifted patch grid)`.
    lifted: Vec<(usize, LiftedGrid)>,
    warnings: Vec<StepWarning>,
    text_tokens: usize,
}

impl GeomVla {
    /// Builds the policy reading (or, with a `VarMap`, creating) weights under the prefixes
    /// `florence2`, `trajectory`, `motion`, `action` and `joint` of `vb`. The tokenizer is the
    /// byte-level fallback until [`GeomVla::with_tokenizer`].
    pub fn new(cfg: &GeomVlaConfig, vb: VarBuilder) -> Result<Self, PolicyError> {
        cfg.validate()?;
        let d = cfg.florence2.hidden_size();
        let florence = Florence2Encoder::new(&cfg.florence2, vb.pp("florence2"))?;
        let (trajectory, motion) = if cfg.ablation.uses_trajectory() {
            let t = TrajectoryDenoiser::new(&cfg.trajectory, d, vb.pp("trajectory"))?;
            let m = MotionFusion::new(
                cfg.trajectory.hidden_dim,
                d,
                cfg.motion_heads,
                cfg.ablation == Ablation::DenoisedTrace,
                vb.pp("motion"),
            )?;
            (Some(t), Some(m))
        } else {
            (None, None)
        };
        let action = ActionDenoiser::new(&cfg.action, d, vb.pp("action"))?;
        let joint = match &cfg.joint {
            Some(j) => Some(JointDenoiser::new(
                j,
                cfg.action.arms,
                cfg.action.horizon,
                d,
                cfg.action.hidden_dim,
                vb.pp("joint"),
            )?),
            None => None,
        };
        Ok(Self {
            tokenizer: TextTokenizer::byte_level(cfg.florence2.text.vocab_size),
            cfg: cfg.clone(),
            device: vb.device().clone(),
            florence,
            trajectory,
            motion,
            action,
            joint,
            frozen_vlm: false,
            frozen_vision_stages: 0,
            stem_cache: None,
            pixel_cache: None,
            feature_cache: None,
            frozen_trajectory: false,
            trajectory_cache: None,
        })
    }

    /// With `frozen`, the VLM's outputs are detached: no gradient (and no backward work)
    /// reaches Florence-2 from either training loss.
    pub fn with_frozen_vlm(mut self, frozen: bool) -> Self {
        self.frozen_vlm = frozen;
        self
    }

    /// Keeps DaViT's first `stages` stages fixed while the rest of Florence-2 trains: their
    /// output is computed once per camera image and kept (like [`GeomVla::with_pixel_cache`],
    /// for training), and no gradient reaches them. 0: none fixed. A frozen VLM
    /// ([`GeomVla::with_frozen_vlm`]) overrides it. More stages than DaViT has is an error at
    /// the first step.
    pub fn with_frozen_vision_stages(mut self, stages: usize) -> Self {
        self.frozen_vision_stages = stages;
        self.stem_cache = (stages > 0).then(|| Arc::new(StemCache::default()));
        self
    }

    /// With a frozen VLM ([`GeomVla::with_frozen_vlm`]), keeps Florence-2's tokens of every
    /// observation for the next time it is seen (training): a step then runs the denoisers
    /// only. Without a frozen VLM the cache is not used (the tokens change every step).
    pub fn with_feature_cache(mut self) -> Self {
        self.feature_cache = Some(Arc::new(FeatureCache::default()));
        self
    }

    /// Keeps the trajectory denoiser fixed (stage two from a stage-one checkpoint, a
    /// deviation from the paper, which trains it on with the action loss): its outputs are
    /// detached and its noise is a function of the front view and instruction rather than of
    /// the step's seed, so with a frozen VLM its part of each observation's motion stage is
    /// computed once and kept, and a step costs about what the without-motion ablation's does.
    /// Inference is unchanged.
    pub fn with_frozen_trajectory(mut self, frozen: bool) -> Self {
        self.frozen_trajectory = frozen;
        self.trajectory_cache = frozen.then(|| Arc::new(TrajectoryCache::default()));
        self
    }

    /// Observations held by the trajectory cache (0 without one).
    pub fn trajectory_cache_len(&self) -> usize {
        self.trajectory_cache.as_ref().map_or(0, |c| c.len())
    }

    /// Camera images held by the stem cache (0 without one).
    pub fn stem_cache_len(&self) -> usize {
        self.stem_cache.as_ref().map_or(0, |c| c.len())
    }

    /// Observations held by the feature cache (0 without one).
    pub fn feature_cache_len(&self) -> usize {
        self.feature_cache.as_ref().map_or(0, |c| c.len())
    }

    /// Keeps every camera image's resized Florence-2 pixels for the next time the same image is
    /// seen (for training, where each sample comes back every epoch; a live policy sees each
    /// image once and should not keep them).
    pub fn with_pixel_cache(mut self) -> Self {
        self.pixel_cache = Some(Arc::new(PixelCache::default()));
        self
    }

    /// Uses `tokenizer` for instructions.
    pub fn with_tokenizer(mut self, tokenizer: TextTokenizer) -> Self {
        self.tokenizer = tokenizer;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &GeomVlaConfig {
        &self.cfg
    }

    /// The instruction tokenizer in use.
    pub fn tokenizer(&self) -> &TextTokenizer {
        &self.tokenizer
    }

    /// Parameter count per top-level module (`florence2`, `trajectory`, `motion`, `action`,
    /// `joint`) of this model's configuration.
    pub fn parameter_counts(&self) -> Result<Vec<(String, usize)>, PolicyError> {
        parameter_counts(&self.cfg)
    }

    /// Checks the observation against the model.
    fn check(&self, obs: &Observation) -> Result<(), PolicyError> {
        obs.validate()?;
        let cfg = &self.cfg;
        if obs.views.len() != cfg.views.len() {
            return Err(PolicyError::ViewCount {
                got: obs.views.len(),
                expected: cfg.views.len(),
                names: cfg.views.join(", "),
                preset: cfg.preset.clone(),
            });
        }
        if obs.proprio.len() != cfg.action.arms {
            return Err(PolicyError::ArmCount {
                got: obs.proprio.len(),
                expected: cfg.action.arms,
                preset: cfg.preset.clone(),
            });
        }
        let grid = self.florence.config().patch_grid();
        for (i, v) in obs.views.iter().enumerate() {
            let g = if i == 0 {
                grid.max(cfg.trajectory.anchor_grid)
            } else {
                grid
            };
            if (v.width as usize) < g || (v.height as usize) < g {
                return Err(PolicyError::ImageTooSmall {
                    view: v.name.clone(),
                    width: v.width,
                    height: v.height,
                    grid: g,
                });
            }
        }
        Ok(())
    }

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

        let Conditioned {
            scene_mot,
            scene_positions,
            scene_valid,
            language,
            proprio,
            stage,
            lifted,
            warnings,
            text_tokens: l,
        } = self.condition(obs, &mut rng, &mut timings)?;
        let t2 = Instant::now();
        let acfg = &self.cfg.action;
        let grid = self.florence.config().patch_grid();
        let actx = self.action.prepare(ActionConditioning {
            scene: &scene_mot,
            scene_positions: &scene_positions,
            scene_valid: Some(&scene_valid),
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
                    scene: &scene_mot,
                    scene_positions: &scene_positions,
                    scene_valid: Some(&scene_valid),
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

    /// Florence-2 over the views `views` of `obs` (the front view, index 0, first: the
    /// language and pooled tokens are read from its encoding) with the instruction: patch
    /// tokens `(V', P, D)`, the front view's pooled token `(1, 1, D)` and the language tokens
    /// `(1, L, D)`. Views are encoded independently, so leaving one out changes no other's
    /// tokens.
    pub(super) fn encode_vlm(
        &self,
        obs: &Observation,
        views: &[usize],
    ) -> Result<VlmFeatures, PolicyError> {
        match (&self.feature_cache, self.frozen_vlm) {
            (Some(cache), true) => cache.get_or_encode(obs, views, || self.run_vlm(obs, views)),
            _ => self.run_vlm(obs, views),
        }
    }

    /// [`GeomVla::encode_vlm`] without the feature cache.
    fn run_vlm(&self, obs: &Observation, views: &[usize]) -> Result<VlmFeatures, PolicyError> {
        let dev = &self.device;
        let fcfg = self.florence.config();
        let (s, grid, d) = (fcfg.image_size(), fcfg.patch_grid(), fcfg.hidden_size());
        if views.first() != Some(&0) {
            return Err(PolicyError::Candle(candle_core::Error::Msg(format!(
                "encode_vlm: views {views:?} must start with the front view 0"
            ))));
        }
        let pixels = |v: &CameraView| match &self.pixel_cache {
            Some(cache) => cache.pixels(v, s, dev),
            None => preprocess_image(&v.rgb, v.width, v.height, s, dev),
        };
        let image = match (&self.stem_cache, self.frozen_vlm) {
            (Some(cache), false) => {
                let k = self.frozen_vision_stages;
                let stems = views
                    .iter()
                    .map(|&i| {
                        let v = &obs.views[i];
                        cache.get_or_compute(v, || {
                            self.florence.vision_stem(&pixels(v)?.unsqueeze(0)?, k)
                        })
                    })
                    .collect::<candle_core::Result<Vec<_>>>()?;
                self.florence
                    .encode_image_from(&Tensor::cat(&stems, 0)?, k)?
            }
            _ => {
                let pixels = views
                    .iter()
                    .map(|&i| pixels(&obs.views[i]))
                    .collect::<candle_core::Result<Vec<_>>>()?;
                self.florence.encode_image(&Tensor::stack(&pixels, 0)?)?
            }
        };
        let views = views.len();
        let n_img = image.dim(1)?;
        let max_text = fcfg.text.max_position_embeddings.saturating_sub(n_img);
        let ids = self
            .tokenizer
            .encode(&obs.instruction, max_text)
            .map_err(PolicyError::Tokenizer)?;
        let l = ids.len();
        let ids = Tensor::new(ids.as_slice(), dev)?.unsqueeze(0)?;
        let text = self
            .florence
            .embed_text(&ids)?
            .broadcast_as((views, l, d))?
            .contiguous()?;
        let encoded = self.florence.encode(&image, &text)?;
        let encoded = if self.frozen_vlm {
            encoded.detach()
        } else {
            encoded
        };
        Ok(VlmFeatures {
            language: encoded.narrow(0, 0, 1)?.narrow(1, n_img, l)?.contiguous()?,
            pooled_front: encoded.narrow(0, 0, 1)?.narrow(1, 0, 1)?,
            patches: encoded.narrow(1, 1, grid * grid)?,
            text_tokens: l,
        })
    }

    /// Everything the action denoiser is conditioned on: VLM tokens, lifted scene tokens
    /// (with their depth validity), the motion latent fused into them, proprioception. A view
    /// without any valid depth is left out with a warning; only when every view is, the step
    /// is refused. Draws the trajectory noise from `rng`.
    fn condition(
        &self,
        obs: &Observation,
        rng: &mut ChaCha8Rng,
        timings: &mut StepTimings,
    ) -> Result<Conditioned, PolicyError> {
        let dev = &self.device;
        let fcfg = self.florence.config();
        let (grid, d) = (fcfg.patch_grid(), fcfg.hidden_size());

        // --- Lifted scene tokens (before the VLM: a view without depth is not encoded).
        let t1 = Instant::now();
        let mut lifted = Vec::with_capacity(obs.views.len());
        let mut warnings = Vec::new();
        for (i, v) in obs.views.iter().enumerate() {
            match lift_grid(v, grid) {
                Ok(g) => lifted.push((i, g)),
                Err(ModelError::NoValidDepth { view, points }) => {
                    warnings.push(StepWarning::ViewWithoutDepth { view, points })
                }
                Err(e) => return Err(e.into()),
            }
        }
        if lifted.is_empty() {
            let names: Vec<&str> = obs.views.iter().map(|v| v.name.as_str()).collect();
            return Err(PolicyError::NoDepth {
                views: names.join(", "),
            });
        }
        let lift_ms = ms(t1);

        let t0 = Instant::now();
        // The front view is always encoded: the language and global tokens come from it.
        let mut encoded: Vec<usize> = vec![0];
        encoded.extend(lifted.iter().map(|(i, _)| *i).filter(|&i| i != 0));
        let VlmFeatures {
            patches,
            pooled_front,
            language,
            text_tokens: l,
        } = self.encode_vlm(obs, &encoded)?;
        timings.vlm_ms = ms(t0);

        let t1 = Instant::now();
        // `encoded` is the lifted views in order, behind the front view when it has no depth.
        let first = usize::from(lifted[0].0 != 0);
        let scene =
            patches
                .narrow(0, first, lifted.len())?
                .reshape((1, lifted.len() * grid * grid, d))?;
        let scene_points: Vec<[f32; 3]> = lifted
            .iter()
            .flat_map(|(_, g)| g.positions.clone())
            .collect();
        let scene_positions = points_tensor(&scene_points, dev)?;
        let masks = lifted
            .iter()
            .map(|(_, g)| g.mask_tensor(dev))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let scene_valid = Tensor::cat(&masks, 0)?.unsqueeze(0)?;

        // --- Trajectory field → motion tokens, on the front view's valid anchors.
        let stage = match (&self.trajectory, &self.motion) {
            (Some(traj), Some(motion)) => {
                let st =
                    self.motion_stage(traj, motion, obs, &patches, &pooled_front, &language, rng)?;
                if st.is_none() {
                    warnings.push(StepWarning::AnchorsWithoutDepth {
                        view: obs.views[0].name.clone(),
                        anchors: self.cfg.trajectory.num_anchors(),
                    });
                }
                st
            }
            _ => None,
        };
        timings.trajectory_ms = lift_ms + ms(t1);

        // --- Fusion of the motion tokens into the scene tokens.
        let t2 = Instant::now();
        let scene_mot = match (&stage, &self.motion) {
            (Some(st), Some(motion)) => motion.fuse(
                &scene,
                &scene_positions,
                &st.motion_tokens,
                &st.motion_positions,
            )?,
            _ => scene.clone(),
        };
        let acfg = &self.cfg.action;
        let proprio: Vec<f32> = obs
            .proprio
            .iter()
            .flat_map(|a| proprio_features(&a.ee_pose_base, a.gripper_open))
            .collect();
        let proprio = Tensor::from_vec(proprio, (1, acfg.arms, PROPRIO_DIM), dev)?;
        timings.action_ms = ms(t2);
        Ok(Conditioned {
            scene_mot,
            scene_positions,
            scene_valid,
            language,
            proprio,
            stage,
            lifted,
            warnings,
            text_tokens: l,
        })
    }
}
