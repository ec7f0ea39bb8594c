//! The 3D action denoiser network and its rectified-flow loss.
//!
//! Noisy action chunks become action tokens placed at their (denormalised, metric) translations.
//! Each of the shared blocks runs
//! `CrossAttn3D(f_a, [f_v^mot; proprio; f_ℓ]) → SelfAttn3D(f_a) → adaLN-FFN(f_a; λ, p)`, all with
//! 3D RoPE (language tokens carry no position; proprio tokens sit at the current end-effector
//! positions). Heads read the translation and rotation velocities and a gripper-open logit.

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use nalgebra::Isometry3;

use super::config::{ActionConfig, FlowPrediction};
use super::mode::ActionMode;
use crate::flow;
use crate::layers::block3d::geometric_context;
use crate::layers::{GeometricBlock, KeyValues, LayerNorm, Linear, Mlp, layer_norm, linear};
use crate::rope3d::{Rope3d, RopeTables};
use crate::rotation::RotationFormat;

/// Floor of `1 − τ` when a data prediction is turned into a velocity.
const MIN_REMAINING: f64 = 0.05;

/// Width of one arm's proprioception vector: position (3), 6D rotation (6), gripper open (1).
pub const PROPRIO_DIM: usize = 10;

/// `[x, y, z, r00, r10, r20, r01, r11, r21, gripper_open]` of one arm (base frame, metres).
pub fn proprio_features(ee_pose_base: &Isometry3<f64>, gripper_open: f64) -> [f32; PROPRIO_DIM] {
    let t = ee_pose_base.translation.vector;
    let r = RotationFormat::SixD.encode(&ee_pose_base.rotation.to_rotation_matrix());
    let mut out = [0f32; PROPRIO_DIM];
    out[0] = t.x as f32;
    out[1] = t.y as f32;
    out[2] = t.z as f32;
    for (o, v) in out[3..9].iter_mut().zip(r) {
        *o = v as f32;
    }
    out[9] = gripper_open as f32;
    out
}

/// Numerically stable `BCE(σ(x), y) = max(x,0) - x·y + log(1 + e^{-|x|})`, averaged.
pub fn bce_with_logits(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    let softplus = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    (logits.relu()? - (logits * targets)?)?
        .add(&softplus)?
        .mean_all()
}

/// Inputs the denoiser attends to, shared by every flow step of one policy query.
#[derive(Clone, Copy, Debug)]
pub struct ActionConditioning<'a> {
    /// Motion-aware scene tokens `f_v^mot`: `(B, Ns, D_vlm)`.
    pub scene: &'a Tensor,
    /// Their base-frame positions, metres: `(B, Ns, 3)`.
    pub scene_positions: &'a Tensor,
    /// `(B, Ns)`: 1 for scene tokens with valid depth, 0 for tokens no attention may read
    /// (their features and positions cannot change the output); `None`: all are valid.
    pub scene_valid: Option<&'a Tensor>,
    /// Language tokens `f_ℓ`: `(B, L, D_vlm)`.
    pub language: &'a Tensor,
    /// Proprioception per arm, [`proprio_features`]: `(B, arms, PROPRIO_DIM)`.
    pub proprio: &'a Tensor,
}

/// Precomputed keys/values of the conditioning tokens for every block.
#[derive(Clone, Debug)]
pub struct ActionContext {
    kv: Vec<KeyValues>,
    cond: Tensor,
    current_positions: Tensor,
}

/// One evaluation of the velocity field.
#[derive(Clone, Debug)]
pub struct VelocityOutput {
    /// Translation velocity in normalised units: `(B, T, 3)`.
    pub translation: Tensor,
    /// Rotation velocity: `(B, T, r)`.
    pub rotation: Tensor,
    /// Gripper-open logits: `(B, T)`.
    pub gripper_logit: Tensor,
    /// The clean chunk this evaluation points at, `x_τ + (1 − τ)·u`: `(B, T, 3 + r)`.
    pub estimate: Tensor,
    /// Final action features `f_a`: `(B, T, hidden)`.
    pub features: Tensor,
    /// Metric base-frame positions the tokens were placed at: `(B, T, 3)`.
    pub positions: Tensor,
}

impl VelocityOutput {
    /// `[translation; rotation]` velocity `(B, T, 3 + r)`.
    pub fn velocity(&self) -> Result<Tensor> {
        Tensor::cat(&[&self.translation, &self.rotation], D::Minus1)
    }
}

/// Action-loss terms of Eq. (action_loss).
#[derive(Clone, Debug)]
pub struct ActionLoss {
    /// `flow + bce`.
    pub total: Tensor,
    /// `‖v_θ - v*‖²` (velocity prediction) or `‖x̂₁ - x₁‖²` (data prediction), summed over
    /// channels, averaged over tokens and batch.
    pub flow: Tensor,
    /// Gripper-open BCE with logits.
    pub bce: Tensor,
    /// The joint-angle denoiser's flow loss (GeomVLA-JA), included in `total`; `None`
    /// without a joint-angle denoiser.
    pub joint: Option<Tensor>,
}

/// A sampled chunk.
#[derive(Clone, Debug)]
pub struct ActionSample {
    /// Denoised action vectors (normalised translation, rotation): `(B, T, 3 + r)`.
    pub actions: Tensor,
    /// Gripper-open logits of the last flow step: `(B, T)`.
    pub gripper_logit: Tensor,
    /// Output of the first velocity evaluation (on pure noise), for the joint-angle denoiser.
    pub first: VelocityOutput,
}

/// The 3D action denoiser.
#[derive(Clone, Debug)]
pub struct ActionDenoiser {
    cfg: ActionConfig,
    ctx_norm: LayerNorm,
    ctx_proj: Linear,
    /// `context_positions`: the normalised position of a conditioning token → its features.
    context_position: Option<Linear>,
    proprio_token: Linear,
    proprio_cond: Linear,
    time_mlp: Mlp,
    action_in: Linear,
    step_embed: Tensor,
    blocks: Vec<GeometricBlock>,
    out_norm: LayerNorm,
    head_translation: Linear,
    head_rotation: Linear,
    head_gripper: Linear,
    rope: Rope3d,
    denorm_scale: Tensor,
    denorm_offset: Tensor,
}

impl ActionDenoiser {
    /// Builds the denoiser for conditioning tokens of width `context_dim` (the VLM width).
    pub fn new(cfg: &ActionConfig, context_dim: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate()
            .map_err(|e| candle_core::Error::Msg(format!("invalid action config: {e}")))?;
        let h = cfg.hidden_dim;
        let mut blocks = Vec::with_capacity(cfg.layers);
        for i in 0..cfg.layers {
            blocks.push(GeometricBlock::new(
                h,
                cfg.heads,
                cfg.ffn_dim,
                h,
                vb.pp(format!("blocks.{i}")),
            )?);
        }
        let (scale, offset) = cfg.normalizer.denormalise_affine();
        let dev = vb.device();
        let to_t = |a: [f64; 3]| -> Result<Tensor> {
            Tensor::from_vec(a.map(|v| v as f32).to_vec(), (1, 1, 3), dev)?.to_dtype(vb.dtype())
        };
        Ok(Self {
            ctx_norm: layer_norm(context_dim, 1e-6, vb.pp("ctx_norm"))?,
            ctx_proj: linear(context_dim, h, vb.pp("ctx_proj"))?,
            context_position: match cfg.context_positions {
                true => Some(linear(3, h, vb.pp("context_position"))?),
                false => None,
            },
            proprio_token: linear(PROPRIO_DIM, h, vb.pp("proprio_token"))?,
            proprio_cond: linear(PROPRIO_DIM * cfg.arms, h, vb.pp("proprio_cond"))?,
            time_mlp: Mlp::new(h, h, h, vb.pp("time_mlp"))?,
            action_in: linear(cfg.action_dim(), h, vb.pp("action_in"))?,
            step_embed: vb.get_with_hints(
                (cfg.tokens(), h),
                "step_embed",
                Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?,
            blocks,
            out_norm: layer_norm(h, 1e-6, vb.pp("out_norm"))?,
            head_translation: linear(h, 3, vb.pp("head_translation"))?,
            head_rotation: linear(h, cfg.rotation.dim(), vb.pp("head_rotation"))?,
            head_gripper: linear(h, 1, vb.pp("head_gripper"))?,
            rope: Rope3d::with_band(h / cfg.heads, cfg.rope)?,
            denorm_scale: to_t(scale)?,
            denorm_offset: to_t(offset)?,
            cfg: cfg.clone(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ActionConfig {
        &self.cfg
    }

    /// Projects the conditioning tokens once per policy query.
    pub fn prepare(&self, c: ActionConditioning) -> Result<ActionContext> {
        let (b, arms, pd) = c.proprio.dims3()?;
        if arms != self.cfg.arms || pd != PROPRIO_DIM {
            candle_core::bail!(
                "proprio must be (B, {}, {PROPRIO_DIM}), got {:?}",
                self.cfg.arms,
                c.proprio.dims()
            );
        }
        let mut scene = self.ctx_proj.forward(&self.ctx_norm.forward(c.scene)?)?;
        if let Some(p) = &self.context_position {
            scene = (scene + p.forward(&self.normalise_positions(c.scene_positions)?)?)?;
        }
        let lang = self.ctx_proj.forward(&self.ctx_norm.forward(c.language)?)?;
        let current_positions = c.proprio.narrow(D::Minus1, 0, 3)?.contiguous()?;
        let proprio_in = if self.cfg.proprio_normalised {
            let normalised = self.normalise_positions(&current_positions)?;
            Tensor::cat(
                &[
                    &normalised,
                    &c.proprio.narrow(D::Minus1, 3, PROPRIO_DIM - 3)?,
                ],
                D::Minus1,
            )?
        } else {
            c.proprio.clone()
        };
        let proprio = self.proprio_token.forward(&proprio_in)?;
        let kv = geometric_context(
            &self.blocks,
            &self.rope,
            (&scene, c.scene_positions, c.scene_valid),
            (&proprio, &current_positions),
            &lang,
        )?;
        let cond = self
            .proprio_cond
            .forward(&proprio_in.reshape((b, arms * PROPRIO_DIM))?)?;
        Ok(ActionContext {
            kv,
            cond,
            current_positions,
        })
    }

    /// Metric base-frame positions `(B, N, 3)` in the action's normalised units.
    fn normalise_positions(&self, metres: &Tensor) -> Result<Tensor> {
        metres
            .broadcast_sub(&self.denorm_offset)?
            .broadcast_div(&self.denorm_scale)
    }

    /// Metric base-frame positions of the action tokens of `x: (B, T, 3 + r)` (no gradient).
    pub fn token_positions(&self, x: &Tensor, ctx: &ActionContext) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let metres = x
            .narrow(D::Minus1, 0, 3)?
            .detach()
            .broadcast_mul(&self.denorm_scale)?
            .broadcast_add(&self.denorm_offset)?;
        let (arms, hz) = (self.cfg.arms, self.cfg.horizon);
        let current = ctx.current_positions.detach().unsqueeze(2)?;
        let per_arm = metres.reshape((b, arms, hz, 3))?;
        let out = match self.cfg.mode {
            ActionMode::Absolute => return Ok(metres),
            ActionMode::CurrentRelative => per_arm.broadcast_add(&current)?,
            ActionMode::Chained => per_arm.cumsum(2)?.broadcast_add(&current)?,
        };
        out.reshape((b, t, 3))
    }

    /// One evaluation of the velocity field at noisy actions `x: (B, T, 3 + r)`, times `(B,)`.
    pub fn velocity(
        &self,
        x: &Tensor,
        tau: &Tensor,
        ctx: &ActionContext,
    ) -> Result<VelocityOutput> {
        let (_, t, c) = x.dims3()?;
        if t != self.cfg.tokens() || c != self.cfg.action_dim() {
            candle_core::bail!(
                "noisy actions must be (B, {}, {}), got {:?}",
                self.cfg.tokens(),
                self.cfg.action_dim(),
                x.dims()
            );
        }
        let positions = self.token_positions(x, ctx)?;
        let tables: RopeTables = self.rope.tables(&positions)?;
        let temb = flow::sinusoidal_embedding(tau, self.cfg.hidden_dim)?.to_dtype(x.dtype())?;
        let cond = (self.time_mlp.forward(&temb)? + &ctx.cond)?;
        // Each token starts from its noisy action, its chunk step and the flow time (with
        // proprioception): the step embedding is as large as the action's own projection, so
        // the steps of a chunk are told apart from the first update on.
        let mut h = self
            .action_in
            .forward(x)?
            .broadcast_add(&self.step_embed.unsqueeze(0)?)?
            .broadcast_add(&cond.unsqueeze(1)?)?;
        for (blk, kv) in self.blocks.iter().zip(&ctx.kv) {
            h = blk.forward(&h, &tables, kv, &cond)?;
        }
        let features = self.out_norm.forward(&h)?;
        let head = Tensor::cat(
            &[
                self.head_translation.forward(&features)?,
                self.head_rotation.forward(&features)?,
            ],
            D::Minus1,
        )?;
        // (1 − τ) per sample, broadcast over tokens and channels; floored where the data
        // prediction divides by it (sampling never reaches τ = 1).
        let remaining = tau.affine(-1.0, 1.0)?.reshape((tau.dim(0)?, 1, 1))?;
        let (velocity, estimate) = match self.cfg.prediction {
            FlowPrediction::Velocity => {
                let estimate = (x + head.broadcast_mul(&remaining)?)?;
                (head, estimate)
            }
            FlowPrediction::Data => {
                let v = (&head - x)?.broadcast_div(&remaining.clamp(MIN_REMAINING, 1.0)?)?;
                (v, head)
            }
        };
        let r = self.cfg.rotation.dim();
        Ok(VelocityOutput {
            translation: velocity.narrow(D::Minus1, 0, 3)?,
            rotation: velocity.narrow(D::Minus1, 3, r)?,
            gripper_logit: self.head_gripper.forward(&features)?.squeeze(D::Minus1)?,
            estimate,
            features,
            positions,
        })
    }

    /// Rectified-flow loss for target actions `(B, T, 3 + r)`, gripper targets `(B, T)` in
    /// {0, 1}, Gaussian `noise` like the targets and flow times `tau: (B,)`.
    pub fn loss(
        &self,
        target: &Tensor,
        gripper_open: &Tensor,
        noise: &Tensor,
        tau: &Tensor,
        ctx: &ActionContext,
    ) -> Result<ActionLoss> {
        let x = flow::interpolate(noise, target, tau)?;
        let out = self.velocity(&x, tau, ctx)?;
        let error = match self.cfg.prediction {
            FlowPrediction::Velocity => (out.velocity()? - flow::target_velocity(noise, target)?)?,
            FlowPrediction::Data => (&out.estimate - target)?,
        };
        let flow = error.sqr()?.sum(D::Minus1)?.mean_all()?;
        let bce = bce_with_logits(&out.gripper_logit, &gripper_open.to_dtype(DType::F32)?)?;
        Ok(ActionLoss {
            total: (&flow + &bce)?,
            flow,
            bce,
            joint: None,
        })
    }

    /// Euler-samples a chunk from `noise: (B, T, 3 + r)` in `steps` steps.
    pub fn sample(
        &self,
        noise: &Tensor,
        ctx: &ActionContext,
        steps: usize,
    ) -> Result<ActionSample> {
        let mut first: Option<VelocityOutput> = None;
        let mut last_logit: Option<Tensor> = None;
        let actions = flow::euler_sample(noise, steps, |x, tau| {
            let out = self.velocity(x, tau, ctx)?;
            let v = out.velocity()?;
            last_logit = Some(out.gripper_logit.clone());
            if first.is_none() {
                first = Some(out);
            }
            Ok(v)
        })?;
        match (first, last_logit) {
            (Some(first), Some(gripper_logit)) => Ok(ActionSample {
                actions,
                gripper_logit,
                first,
            }),
            _ => candle_core::bail!("action sampling ran no flow step"),
        }
    }
}
