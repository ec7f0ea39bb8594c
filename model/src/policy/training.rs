//! Training losses through the whole policy: the action loss of Eq. (action_loss) (stage
//! two) and the motion-weighted trajectory flow loss (stage one).

use std::borrow::Cow;

use candle_core::{DType, Tensor};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::feature_noise::feature_noise;
use super::{GeomVla, PolicyError, StepTimings, arbitrary_frame, normal, transform_observation};
use crate::action::{ActionConditioning, ActionLoss};
use crate::config::Ablation;
use crate::error::ModelError;
use crate::joint::{JOINT_SCALE, JOINTS_PER_ARM, JointConditioning};
use crate::lifting::{lift_anchors, project};
use crate::observation::Observation;
use crate::trajectory::TrackTarget;

/// The demonstrated chunk of one training sample.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionTarget {
    /// End-effector poses `[arm][step]` in the base frame (horizon steps per arm).
    pub poses: Vec<Vec<Isometry3<f64>>>,
    /// Gripper open (1) / closed (0) `[arm][step]`.
    pub gripper_open: Vec<Vec<f64>>,
    /// The follower's joint angles `[arm][step][joint]` (radians, waist … gripper) at the
    /// same steps: the targets of the joint-angle denoiser (GeomVLA-JA); may be empty for a
    /// model without one.
    pub joints: Vec<Vec<[f64; JOINTS_PER_ARM]>>,
}

impl GeomVla {
    /// The action loss of Eq. (action_loss) for one demonstration sample: flow time `λ` and
    /// noise are drawn from `ChaCha8Rng(seed)`; gradients reach the VLM, the trajectory
    /// denoiser (through the motion fusion, once its zero-initialised scale has moved) and the
    /// action denoiser. With a joint-angle denoiser (GeomVLA-JA) its flow loss on the
    /// demonstrated joints is added, conditioned as at inference on the action denoiser's
    /// first velocity evaluation (at `τ = 0` on the action noise). Build the model on a
    /// `VarMap` to train it.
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
                    joints: target.joints.clone(),
                };
                (
                    Cow::Owned(transform_observation(obs, &t)),
                    Cow::Owned(moved),
                )
            }
            _ => (Cow::Borrowed(obs), Cow::Borrowed(target)),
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
        // Feature noise blurs the scene tokens only, never the object tokens behind them.
        let attended = c.attended(&feature_noise(&c.scene_mot, self.feature_noise, seed)?)?;
        let actx = self.action.prepare(ActionConditioning {
            scene: &attended.scene,
            scene_positions: &attended.positions,
            scene_valid: Some(&attended.valid),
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
        let mut loss = self.action.loss(&x1, &grip, &noise, &tau, &actx)?;
        if let Some(joint) = &self.joint {
            if target.joints.len() != acfg.arms || target.joints.iter().any(|a| a.len() != h) {
                return Err(PolicyError::Target(format!(
                    "the model has a joint-angle denoiser: expected {} arm(s) × {h} steps of \
                     joint angles",
                    acfg.arms
                )));
            }
            let first = self
                .action
                .velocity(&noise, &Tensor::zeros(1, DType::F32, dev)?, &actx)?;
            let first = self.one_step_action(first, &actx)?;
            let jctx = joint.prepare(JointConditioning {
                scene: &attended.scene,
                scene_positions: &attended.positions,
                scene_valid: Some(&attended.valid),
                language: &c.language,
                action: &first,
                proprio: &c.proprio,
            })?;
            let q: Vec<f32> = target
                .joints
                .iter()
                .flatten()
                .flat_map(|j| j.map(|v| (v / JOINT_SCALE) as f32))
                .collect();
            let q = Tensor::from_vec(q, (1, acfg.tokens(), JOINTS_PER_ARM), dev)?;
            let jnoise = normal(&mut rng, &[1, acfg.tokens(), JOINTS_PER_ARM], dev)?;
            let jtau = Tensor::new(&[rng.random::<f32>()], dev)?;
            let jl = joint.loss(&q, &jnoise, &jtau, &jctx)?;
            loss.total = (&loss.total + &jl)?;
            loss.joint = Some(jl);
        }
        Ok(loss)
    }
}

impl GeomVla {
    /// The motion-weighted rectified-flow loss of the 3D scene trajectory denoiser for one
    /// sample (stage one): the front view's anchors are lifted as in [`GeomVla::step`], the
    /// targets are `tracks` (metric base-frame increments with their validity mask). Anchors
    /// without valid depth are left out as in [`GeomVla::step`]; with none valid the loss is a
    /// constant 0 (nothing to learn). Noise and flow time come from `ChaCha8Rng(seed)`. Freeze
    /// the VLM with [`GeomVla::with_frozen_vlm`], as the paper does with pretrained Florence-2
    /// weights.
    pub fn trajectory_loss(
        &self,
        obs: &Observation,
        tracks: &TrackTarget,
        seed: u64,
    ) -> Result<candle_core::Tensor, PolicyError> {
        let Some(traj) = &self.trajectory else {
            return Err(PolicyError::Target(format!(
                "the `{}` ablation has no trajectory denoiser to train",
                self.cfg.ablation.name()
            )));
        };
        let (obs, tracks) = match self.cfg.ablation {
            Ablation::ArbitraryFrame { translation, rpy } => {
                let t = arbitrary_frame(translation, rpy);
                let mut moved = tracks.clone();
                for d in &mut moved.increments {
                    let v =
                        t.rotation * nalgebra::Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
                    *d = [v.x as f32, v.y as f32, v.z as f32];
                }
                (
                    Cow::Owned(transform_observation(obs, &t)),
                    Cow::Owned(moved),
                )
            }
            _ => (Cow::Borrowed(obs), Cow::Borrowed(tracks)),
        };
        self.check(&obs)?;
        tracks.validate().map_err(PolicyError::Target)?;
        let tcfg = &self.cfg.trajectory;
        let (n, h) = (tcfg.num_anchors(), tcfg.horizon);
        if tracks.anchors != n || tracks.horizon != h {
            return Err(PolicyError::Target(format!(
                "tracks of {} anchors × {} steps, the `{}` model predicts {n} × {h}",
                tracks.anchors, tracks.horizon, self.cfg.preset
            )));
        }
        let dev = &self.device;
        let anchors = match lift_anchors(&obs.views[0], tcfg.anchor_grid) {
            Ok(a) => a,
            Err(ModelError::NoValidDepth { .. }) => return Ok(Tensor::zeros((), DType::F32, dev)?),
            Err(e) => return Err(e.into()),
        };
        let kept = anchors.valid_indices();
        // Only the front view's tokens enter stage one.
        let vlm = self.encode_vlm(&obs, &[0])?;
        let ctx = self.trajectory_context(
            traj,
            &anchors,
            &kept,
            &vlm.patches,
            &vlm.pooled_front,
            &vlm.language,
        )?;
        let increments = if self.cfg.ablation == Ablation::ImageSpaceMotion {
            image_space_increments(&obs, &anchors.positions, &tracks)
        } else {
            tracks.increments.clone()
        };
        let n = kept.len();
        let rows = |i: &usize| i * h..(i + 1) * h;
        let flat: Vec<f32> = kept
            .iter()
            .flat_map(|i| increments[rows(i)].iter().flatten().copied())
            .collect();
        let target = Tensor::from_vec(flat, (1, n, h, 3), dev)?;
        let mask: Vec<f32> = kept
            .iter()
            .flat_map(|i| tracks.mask[rows(i)].iter().copied())
            .collect();
        let mask = Tensor::from_vec(mask, (1, n, h), dev)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = normal(&mut rng, &[1, n, h, 3], dev)?;
        let tau = Tensor::new(&[rng.random::<f32>()], dev)?;
        Ok(traj.loss(&target, &mask, &noise, &tau, &ctx)?)
    }
}

/// Metric tracks → `(Δu, Δv, Δdepth)` increments of the front view (normalised image
/// coordinates, metres), the targets of the image-space-motion ablation.
fn image_space_increments(
    obs: &Observation,
    anchors: &[[f32; 3]],
    tracks: &TrackTarget,
) -> Vec<[f32; 3]> {
    let front = &obs.views[0];
    let (w, h) = (front.width as f64, front.height as f64);
    let image = |p: &nalgebra::Point3<f64>| {
        project(front, p).map(|q| [(q[0] + 0.5) / w, (q[1] + 0.5) / h, q[2]])
    };
    let mut out = Vec::with_capacity(tracks.increments.len());
    for (i, a) in anchors.iter().enumerate() {
        let mut p = nalgebra::Point3::new(a[0] as f64, a[1] as f64, a[2] as f64);
        let mut prev = image(&p);
        for t in 0..tracks.horizon {
            let d = tracks.increments[i * tracks.horizon + t];
            p += nalgebra::Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
            let next = image(&p);
            out.push(match (prev, next) {
                (Some(a), Some(b)) => std::array::from_fn(|k| (b[k] - a[k]) as f32),
                _ => [0.0; 3],
            });
            prev = next;
        }
    }
    out
}
