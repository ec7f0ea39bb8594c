//! Training: the action loss of Eq. (action_loss) through the whole policy.

use candle_core::Tensor;
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{GeomVla, PolicyError, StepTimings, arbitrary_frame, normal, transform_observation};
use crate::action::{ActionConditioning, ActionLoss};
use crate::config::Ablation;
use crate::observation::Observation;

/// The demonstrated chunk of one training sample.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionTarget {
    /// End-effector poses `[arm][step]` in the base frame (horizon steps per arm).
    pub poses: Vec<Vec<Isometry3<f64>>>,
    /// Gripper open (1) / closed (0) `[arm][step]`.
    pub gripper_open: Vec<Vec<f64>>,
}

impl GeomVla {
    /// The action loss of Eq. (action_loss) for one demonstration sample: flow time `λ` and
    /// noise are drawn from `ChaCha8Rng(seed)`; gradients reach the VLM, the trajectory
    /// denoiser (through the motion fusion, once its zero-initialised scale has moved) and the
    /// action denoiser. Build the model on a `VarMap` to train it.
    pub fn action_loss(
        &self,
        obs: &Observation,
        target: &ActionTarget,
        seed: u64,
    ) -> Result<ActionLoss, PolicyError> {
        let (obs, target) = match self.cfg.ablation {
            Ablation::ArbitraryFrame { translation, rpy } => {
                let t = arbitrary_frame(translation, rpy);
                let moved = ActionTarget {
                    poses: target
                        .poses
                        .iter()
                        .map(|arm| arm.iter().map(|p| t * p).collect())
                        .collect(),
                    gripper_open: target.gripper_open.clone(),
                };
                (transform_observation(obs, &t), moved)
            }
            _ => (obs.clone(), target.clone()),
        };
        self.check(&obs)?;
        let acfg = &self.cfg.action;
        let h = acfg.horizon;
        if target.poses.len() != acfg.arms
            || target.gripper_open.len() != acfg.arms
            || target.poses.iter().any(|a| a.len() != h)
            || target.gripper_open.iter().any(|a| a.len() != h)
        {
            return Err(PolicyError::Target(format!(
                "expected {} arm(s) × {h} steps of poses and gripper states",
                acfg.arms
            )));
        }
        let dev = &self.device;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut timings = StepTimings::default();
        let c = self.condition(&obs, &mut rng, &mut timings)?;
        let actx = self.action.prepare(ActionConditioning {
            scene: &c.scene_mot,
            scene_positions: &c.scene_positions,
            language: &c.language,
            proprio: &c.proprio,
        })?;
        let codec = acfg.codec();
        let mut flat: Vec<f32> = Vec::with_capacity(acfg.tokens() * acfg.action_dim());
        for (arm, poses) in target.poses.iter().enumerate() {
            for row in codec.encode(&obs.proprio[arm].ee_pose_base, poses) {
                flat.extend(row.iter().map(|&v| v as f32));
            }
        }
        let x1 = Tensor::from_vec(flat, (1, acfg.tokens(), acfg.action_dim()), dev)?;
        let grip: Vec<f32> = target
            .gripper_open
            .iter()
            .flatten()
            .map(|&g| g as f32)
            .collect();
        let grip = Tensor::from_vec(grip, (1, acfg.tokens()), dev)?;
        let noise = normal(&mut rng, &[1, acfg.tokens(), acfg.action_dim()], dev)?;
        let tau = Tensor::new(&[rng.random::<f32>()], dev)?;
        Ok(self.action.loss(&x1, &grip, &noise, &tau, &actx)?)
    }
}
