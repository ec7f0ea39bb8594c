//! What the action denoiser is conditioned on for one observation: the lifted scene tokens
//! (a view without depth left out with a warning), the VLM tokens, the motion tokens fused into
//! the scene tokens, and proprioception.

use std::time::Instant;

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;

use super::objects::ObjectInputs;
use super::stage::MotionStage;
use super::{GeomVla, PolicyError, StepTimings, StepWarning, VlmFeatures, ms, points_tensor};
use crate::action::{PROPRIO_DIM, proprio_features};
use crate::error::ModelError;
use crate::lifting::{LiftedGrid, lift_grid};
use crate::observation::Observation;

/// The action denoiser's conditioning for one observation.
pub(super) struct Conditioned {
    pub(super) scene_mot: Tensor,
    pub(super) scene_positions: Tensor,
    /// `(1, Ns)`: 1 where the scene token has valid depth.
    pub(super) scene_valid: Tensor,
    pub(super) language: Tensor,
    pub(super) proprio: Tensor,
    pub(super) stage: Option<MotionStage>,
    /// The views whose tokens the step used: `(view index, lifted patch grid)`.
    pub(super) lifted: Vec<(usize, LiftedGrid)>,
    pub(super) warnings: Vec<StepWarning>,
    pub(super) text_tokens: usize,
    /// The privileged-state diagnostic's object tokens, appended to the scene tokens by
    /// [`Conditioned::attended`].
    pub(super) objects: Option<ObjectInputs>,
}

/// The tokens the action and joint-angle denoisers attend to besides language and
/// proprioception: the scene tokens, then any object tokens.
pub(super) struct Attended {
    pub(super) scene: Tensor,
    pub(super) positions: Tensor,
    pub(super) valid: Tensor,
}

impl Conditioned {
    /// `scene` (this step's scene tokens, `scene_mot` or a noised copy) with its positions and
    /// validity, followed by the object tokens when the model has them.
    pub(super) fn attended(&self, scene: &Tensor) -> candle_core::Result<Attended> {
        Ok(match &self.objects {
            Some(o) => Attended {
                scene: Tensor::cat(&[scene, &o.tokens], 1)?,
                positions: Tensor::cat(&[&self.scene_positions, &o.positions], 1)?,
                valid: Tensor::cat(&[&self.scene_valid, &o.valid], 1)?,
            },
            None => Attended {
                scene: scene.clone(),
                positions: self.scene_positions.clone(),
                valid: self.scene_valid.clone(),
            },
        })
    }
}

impl GeomVla {
    /// Everything the action denoiser is conditioned on: VLM tokens, lifted scene tokens
    /// (with their depth validity), the motion latent fused into them, proprioception. A view
    /// without any valid depth is left out with a warning; only when every view is, the step
    /// is refused. Draws the trajectory noise from `rng`.
    pub(super) fn condition(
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
        let objects = match &self.objects {
            Some(o) => Some(o.inputs(&obs.objects, dev)?),
            None => None,
        };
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
            objects,
        })
    }
}
