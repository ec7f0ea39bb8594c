//! `GeomVla`: the whole policy, one [`GeomVla::step`] per policy query.
//!
//! Per step: Florence-2 encodes every view together with the instruction; the patch tokens are
//! lifted into the base frame with depth and calibration; the front view's 20×20 anchor grid is
//! lifted; the 3D scene trajectory denoiser is evaluated once at `τ = 0` on seeded noise (or as
//! the ablation says) and its decoder features become motion tokens fused into the scene
//! tokens; the 3D action denoiser Euler-samples the action chunk. The trajectories shown to the
//! user are fully denoised separately (`display_ms`).

mod arbitrary_frame;
mod condition;
mod content_cache;
mod error;
mod feature_cache;
mod feature_noise;
mod objects;
mod params;
mod pixel_cache;
mod prediction;
mod semantic;
mod stage;
mod stem_cache;
mod step;
mod text;
mod training;
mod trajectory_cache;
mod vlm;

pub use arbitrary_frame::{arbitrary_frame, transform_observation};
pub use error::PolicyError;
pub use feature_cache::FeatureCache;
pub use params::parameter_counts;
pub use pixel_cache::PixelCache;
pub use prediction::{ActionStep, Prediction, SceneToken, StepTimings, StepWarning};
pub use semantic::SemanticLoss;
pub use stem_cache::StemCache;
pub use step::StepOptions;
pub use text::TextTokenizer;
pub use training::ActionTarget;

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::action::ActionDenoiser;
use crate::config::{Ablation, GeomVlaConfig};
use crate::florence2::Florence2Encoder;
use crate::joint::JointDenoiser;
use crate::motion::MotionFusion;
use crate::observation::Observation;
use crate::trajectory::TrajectoryDenoiser;
use objects::ObjectTokens;
use stage::TrajectoryStage;
use trajectory_cache::TrajectoryCache;
use vlm::VlmFeatures;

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
    /// The privileged-state diagnostic's object tokens (`None` in every preset).
    objects: Option<ObjectTokens>,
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
    /// Training only: relative standard deviation of the noise on the action denoiser's scene
    /// tokens in [`GeomVla::action_loss`] (0: none).
    feature_noise: f64,
}

/// Seeded standard-normal tensor (f32) drawn from `rng` in row-major order.
fn normal(rng: &mut ChaCha8Rng, dims: &[usize], device: &Device) -> candle_core::Result<Tensor> {
    let n: usize = dims.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    Tensor::from_vec(v, dims, device)
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn points_tensor(points: &[[f32; 3]], device: &Device) -> candle_core::Result<Tensor> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (1, points.len(), 3), device)
}

impl GeomVla {
    /// Builds the policy reading (or, with a `VarMap`, creating) weights under the prefixes
    /// `florence2`, `trajectory`, `motion`, `action`, `joint` and `objects` of `vb`. The tokenizer is the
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
        let objects = match cfg.privileged_objects {
            0 => None,
            slots => Some(ObjectTokens::new(slots, d, vb.pp("objects"))?),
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
            objects,
            frozen_vlm: false,
            frozen_vision_stages: 0,
            stem_cache: None,
            pixel_cache: None,
            feature_cache: None,
            frozen_trajectory: false,
            trajectory_cache: None,
            feature_noise: 0.0,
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

    /// Training only: [`GeomVla::action_loss`] adds Gaussian noise to the scene tokens the
    /// action denoiser reads, `sigma` times each token's standard deviation over its channels,
    /// drawn from the sample's seed on a stream of its own. 0 (the default): none. Inference
    /// ([`GeomVla::step`]) never adds it.
    pub fn with_feature_noise(mut self, sigma: f64) -> Self {
        self.feature_noise = sigma;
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
}
