//! The trajectory stage of a step: anchors, the trajectory context, the motion latent per
//! ablation, and display tracks.
//!
//! Anchors without valid depth have no 3D position: they are left out of the trajectory
//! denoiser (its kNN graph, windows and normalisation see only the valid ones), get no motion
//! token and no trajectory.

use candle_core::{DType, Tensor};
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{GeomVla, PolicyError, normal, points_tensor, trajectory_cache};
use crate::config::Ablation;
use crate::error::ModelError;
use crate::flow;
use crate::lifting::{LiftedGrid, lift_anchors, project, unproject};
use crate::motion::MotionFusion;
use crate::observation::{CameraView, Observation};
use crate::trajectory::{TrajectoryContext, TrajectoryDenoiser, integrate_trajectories};

/// Output of the trajectory stage.
pub(super) struct MotionStage {
    pub(super) motion_tokens: Tensor,
    pub(super) motion_positions: Tensor,
    /// Fully denoised metric increments `(1, N, H, 3)`, when already computed.
    pub(super) increments: Option<Tensor>,
    pub(super) anchors: LiftedGrid,
    /// Rows of `anchors` with valid depth, the ones the denoiser ran on.
    pub(super) kept: Vec<usize>,
    /// The denoiser's context and noise, to sample the trajectories for display; `None` for a
    /// frozen denoiser's kept stage (training only).
    pub(super) trace: Option<(TrajectoryContext, Tensor)>,
}

/// What the trajectory denoiser hands the motion fusion, per ablation.
#[derive(Clone, Debug)]
pub(super) enum MotionSource {
    /// Decoder features `(1, N, H, C)`, pooled over the steps.
    Decoder(Tensor),
    /// Encoder tokens `(1, N, C)`, projected (the encoder-only ablation).
    Points(Tensor),
    /// Cumulative offsets `(1, N, H, 3)`, embedded then pooled (the denoised-trace ablation).
    Trace(Tensor),
}

impl MotionSource {
    fn detach(self) -> Self {
        match self {
            Self::Decoder(t) => Self::Decoder(t.detach()),
            Self::Points(t) => Self::Points(t.detach()),
            Self::Trace(t) => Self::Trace(t.detach()),
        }
    }
}

/// The trajectory denoiser's part of the motion stage: everything before the motion fusion's
/// weights.
#[derive(Clone, Debug)]
pub(super) struct TrajectoryStage {
    source: MotionSource,
    increments: Option<Tensor>,
    anchors: LiftedGrid,
    kept: Vec<usize>,
    trace: Option<(TrajectoryContext, Tensor)>,
}

impl TrajectoryStage {
    /// What a frozen denoiser's cache keeps: its outputs detached (no gradient, and no graph
    /// held alive), without the display context.
    fn frozen(self) -> Self {
        Self {
            source: self.source.detach(),
            increments: self.increments.map(|t| t.detach()),
            trace: None,
            ..self
        }
    }
}

impl GeomVla {
    /// The trajectory context of the anchors `rows` of `anchors`; `patches` holds the front
    /// view first.
    pub(super) fn trajectory_context(
        &self,
        traj: &TrajectoryDenoiser,
        anchors: &LiftedGrid,
        rows: &[usize],
        patches: &Tensor,
        pooled_front: &Tensor,
        language: &Tensor,
    ) -> Result<TrajectoryContext, PolicyError> {
        let dev = &self.device;
        let grid = self.florence.config().patch_grid();
        let d = self.florence.config().hidden_size();
        let front = patches.narrow(0, 0, 1)?.reshape((1, grid, grid, d))?;
        let global = Tensor::cat(&[pooled_front, language], 1)?;
        Ok(traj.encode(
            &anchors.positions_of(rows, dev)?.unsqueeze(0)?,
            &anchors.uv_of(rows, dev)?.unsqueeze(0)?,
            &front,
            &global,
        )?)
    }

    /// The motion stage on the front view's valid anchors; `None` when no anchor has valid
    /// depth. With a frozen trajectory denoiser ([`GeomVla::with_frozen_trajectory`]) its part
    /// draws its noise from the observation's content instead of `rng` and is detached (and,
    /// with its cache, computed once per observation).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn motion_stage(
        &self,
        traj: &TrajectoryDenoiser,
        motion: &MotionFusion,
        obs: &Observation,
        patches: &Tensor,
        pooled_front: &Tensor,
        language: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<MotionStage>, PolicyError> {
        let front = &obs.views[0];
        let run = |rng: &mut ChaCha8Rng| {
            self.trajectory_stage(traj, front, patches, pooled_front, language, rng)
        };
        let stage = if self.frozen_trajectory {
            let key = trajectory_cache::key(obs, front);
            let frozen = || {
                let mut content_rng = ChaCha8Rng::seed_from_u64(trajectory_cache::seed(&key));
                Ok::<_, PolicyError>(run(&mut content_rng)?.map(TrajectoryStage::frozen))
            };
            match (&self.trajectory_cache, self.frozen_vlm) {
                (Some(cache), true) => cache.get_or_compute(key, frozen)?,
                _ => frozen()?,
            }
        } else {
            run(rng)?
        };
        let Some(stage) = stage else {
            return Ok(None);
        };
        let motion_tokens = match &stage.source {
            MotionSource::Decoder(features) => motion.pool(features)?,
            MotionSource::Points(tokens) => motion.project_points(tokens)?,
            MotionSource::Trace(offsets) => motion.pool(&motion.embed_trace(offsets)?)?,
        };
        let dev = &self.device;
        let (anchors, kept) = (stage.anchors, stage.kept);
        let motion_positions = if self.cfg.ablation == Ablation::ImageSpaceMotion {
            let pts: Vec<[f32; 3]> = kept
                .iter()
                .map(|&i| (anchors.positions[i], anchors.uv[i]))
                .map(|(p, uv)| {
                    let p = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                    let depth = project(front, &p).map_or(0.0, |q| q[2]);
                    [uv[0], uv[1], depth as f32]
                })
                .collect();
            points_tensor(&pts, dev)?
        } else {
            anchors.positions_of(&kept, dev)?.unsqueeze(0)?
        };
        Ok(Some(MotionStage {
            motion_tokens,
            motion_positions,
            increments: stage.increments,
            anchors,
            kept,
            trace: stage.trace,
        }))
    }

    /// The trajectory denoiser's part of the motion stage, its noise drawn from `rng`.
    fn trajectory_stage(
        &self,
        traj: &TrajectoryDenoiser,
        front: &CameraView,
        patches: &Tensor,
        pooled_front: &Tensor,
        language: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<TrajectoryStage>, PolicyError> {
        let dev = &self.device;
        let tcfg = &self.cfg.trajectory;
        let anchors = match lift_anchors(front, tcfg.anchor_grid) {
            Ok(a) => a,
            Err(ModelError::NoValidDepth { .. }) => return Ok(None),
            Err(e) => return Err(e.into()),
        };
        let kept = anchors.valid_indices();
        let ctx =
            self.trajectory_context(traj, &anchors, &kept, patches, pooled_front, language)?;
        let n = kept.len();
        let f0 = normal(rng, &[1, n, traj.horizon(), 3], dev)?;
        let time = |t: f64| flow::constant_time(t, 1, dev);
        let mut increments = None;
        let source = match self.cfg.ablation {
            Ablation::EncoderOnly => MotionSource::Points(ctx.scene_tokens.clone()),
            Ablation::PartialDenoising { tau } => {
                let (v0, _) = traj.velocity(&f0, &time(0.0)?, &ctx)?;
                let f_tau = (&f0 + (v0 * tau)?)?;
                MotionSource::Decoder(traj.velocity(&f_tau, &time(tau)?, &ctx)?.1)
            }
            Ablation::DenoisedLatent => {
                let f1 = flow::euler_sample(&f0, tcfg.flow_steps, |x, t| {
                    Ok(traj.velocity(x, t, &ctx)?.0)
                })?;
                increments = Some(traj.denormalise(&f1)?);
                MotionSource::Decoder(traj.velocity(&f1, &time(1.0)?, &ctx)?.1)
            }
            Ablation::DenoisedTrace => {
                let inc = traj.sample(&f0, &ctx, tcfg.flow_steps)?;
                let offsets = inc.cumsum(2)?;
                increments = Some(inc);
                MotionSource::Trace(offsets)
            }
            Ablation::Full
            | Ablation::ArbitraryFrame { .. }
            | Ablation::ImageSpaceMotion
            | Ablation::WithoutMotion => {
                MotionSource::Decoder(traj.velocity(&f0, &time(0.0)?, &ctx)?.1)
            }
        };
        Ok(Some(TrajectoryStage {
            source,
            increments,
            anchors,
            kept,
            trace: Some((ctx, f0)),
        }))
    }

    /// Metric increments `(1, K, H, 3)` of the anchors `kept` → base-frame tracks, one per
    /// anchor of the grid (empty for the others). In the image-space-motion ablation the
    /// increments are `(Δu, Δv, Δdepth)` of the front view and are unprojected.
    pub(super) fn display_tracks(
        &self,
        front: &CameraView,
        anchors: &LiftedGrid,
        kept: &[usize],
        increments: &Tensor,
    ) -> Result<Vec<Vec<[f64; 3]>>, PolicyError> {
        let tracks = self.kept_tracks(front, anchors, kept, increments)?;
        let mut out = vec![Vec::new(); anchors.positions.len()];
        for (&i, t) in kept.iter().zip(tracks) {
            out[i] = t;
        }
        Ok(out)
    }

    fn kept_tracks(
        &self,
        front: &CameraView,
        anchors: &LiftedGrid,
        kept: &[usize],
        increments: &Tensor,
    ) -> Result<Vec<Vec<[f64; 3]>>, PolicyError> {
        let dev = &self.device;
        if self.cfg.ablation == Ablation::ImageSpaceMotion {
            let steps = increments
                .cumsum(2)?
                .squeeze(0)?
                .to_dtype(DType::F64)?
                .to_vec3::<f64>()?;
            let (w, h) = (front.width as f64, front.height as f64);
            return Ok(steps
                .iter()
                .zip(
                    kept.iter()
                        .map(|&i| (&anchors.positions[i], &anchors.uv[i])),
                )
                .map(|(track, (p, uv))| {
                    let p0 = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                    let d0 = project(front, &p0).map_or(0.0, |q| q[2]);
                    track
                        .iter()
                        .map(|s| {
                            let u = (uv[0] as f64 + s[0]) * w - 0.5;
                            let v = (uv[1] as f64 + s[1]) * h - 0.5;
                            let q = unproject(front, u, v, d0 + s[2]);
                            [q.x, q.y, q.z]
                        })
                        .collect()
                })
                .collect());
        }
        let anchors_t = anchors.positions_of(kept, dev)?.unsqueeze(0)?;
        let tracks = integrate_trajectories(&anchors_t, increments)?
            .squeeze(0)?
            .to_dtype(DType::F64)?
            .to_vec3::<f64>()?;
        Ok(tracks
            .into_iter()
            .map(|t| t.into_iter().map(|p| [p[0], p[1], p[2]]).collect())
            .collect())
    }
}
