//! The joint-angle denoiser of GeomVLA-JA.
//!
//! Instead of executing the end-effector chunk, a second rectified-flow denoiser predicts joint
//! commands conditioned on the language tokens `f_ℓ`, the motion-aware scene tokens `f_v^mot`
//! and the end-effector action features `f_a` after one velocity-field evaluation of the 3D
//! action denoiser. Joint token `k` of arm `a` sits at the 3D position of the matching action
//! token. Joint angles (radians, the 7 ALOHA joints per arm incl. the gripper) are divided by π
//! for the flow.

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::action::{PROPRIO_DIM, VelocityOutput};
use crate::flow;
use crate::layers::block3d::geometric_context;
use crate::layers::{GeometricBlock, KeyValues, LayerNorm, Linear, Mlp, layer_norm, linear};
use crate::rope3d::Rope3d;

/// Joints per arm: waist, shoulder, elbow, forearm_roll, wrist_angle, wrist_rotate, gripper.
pub const JOINTS_PER_ARM: usize = 7;

/// Radians → flow units.
pub const JOINT_SCALE: f64 = std::f64::consts::PI;

/// Size of the joint-angle denoiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointConfig {
    /// Token width.
    pub hidden_dim: usize,
    /// Geometric blocks.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Feed-forward width.
    pub ffn_dim: usize,
    /// Euler steps at inference.
    pub inference_steps: usize,
}

/// Everything the joint denoiser attends to, for one policy query.
#[derive(Clone, Copy, Debug)]
pub struct JointConditioning<'a> {
    /// `f_v^mot`: `(B, Ns, D_vlm)`.
    pub scene: &'a Tensor,
    /// `(B, Ns, 3)` metres.
    pub scene_positions: &'a Tensor,
    /// `(B, Ns)`: 1 for scene tokens with valid depth, 0 for tokens to ignore; `None`: all.
    pub scene_valid: Option<&'a Tensor>,
    /// `f_ℓ`: `(B, L, D_vlm)`.
    pub language: &'a Tensor,
    /// First velocity evaluation of the action denoiser (features and token positions).
    pub action: &'a VelocityOutput,
    /// Proprioception `(B, arms, PROPRIO_DIM)`.
    pub proprio: &'a Tensor,
}

/// Precomputed keys/values of the joint denoiser's context.
#[derive(Clone, Debug)]
pub struct JointContext {
    kv: Vec<KeyValues>,
    cond: Tensor,
    positions: Tensor,
}

/// The joint-angle denoiser.
#[derive(Clone, Debug)]
pub struct JointDenoiser {
    cfg: JointConfig,
    tokens: usize,
    arms: usize,
    scene_norm: LayerNorm,
    scene_proj: Linear,
    action_norm: LayerNorm,
    action_proj: Linear,
    proprio_cond: Linear,
    time_mlp: Mlp,
    joint_in: Linear,
    step_embed: Tensor,
    blocks: Vec<GeometricBlock>,
    out_norm: LayerNorm,
    head: Linear,
    rope: Rope3d,
}

impl JointDenoiser {
    /// `tokens = arms × horizon` as in the action denoiser; `context_dim` the VLM width;
    /// `action_dim` the action denoiser's hidden width.
    pub fn new(
        cfg: &JointConfig,
        arms: usize,
        horizon: usize,
        context_dim: usize,
        action_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let h = cfg.hidden_dim;
        if cfg.heads == 0 || !h.is_multiple_of(cfg.heads) || h / cfg.heads < 6 {
            candle_core::bail!(
                "joint hidden_dim {h} must split into {} heads of ≥ 6",
                cfg.heads
            );
        }
        let tokens = arms * horizon;
        let blocks = (0..cfg.layers)
            .map(|i| {
                GeometricBlock::new(h, cfg.heads, cfg.ffn_dim, h, vb.pp(format!("blocks.{i}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            scene_norm: layer_norm(context_dim, 1e-6, vb.pp("scene_norm"))?,
            scene_proj: linear(context_dim, h, vb.pp("scene_proj"))?,
            action_norm: layer_norm(action_dim, 1e-6, vb.pp("action_norm"))?,
            action_proj: linear(action_dim, h, vb.pp("action_proj"))?,
            proprio_cond: linear(PROPRIO_DIM * arms, h, vb.pp("proprio_cond"))?,
            time_mlp: Mlp::new(h, h, h, vb.pp("time_mlp"))?,
            joint_in: linear(JOINTS_PER_ARM, h, vb.pp("joint_in"))?,
            // As large as the joints' own projection, so the chunk's steps are told apart
            // from the first update on (as in the action denoiser).
            step_embed: vb.get_with_hints(
                (tokens, h),
                "step_embed",
                Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?,
            blocks,
            out_norm: layer_norm(h, 1e-6, vb.pp("out_norm"))?,
            head: linear(h, JOINTS_PER_ARM, vb.pp("head"))?,
            rope: Rope3d::new(h / cfg.heads)?,
            cfg: cfg.clone(),
            tokens,
            arms,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &JointConfig {
        &self.cfg
    }

    /// Projects the context once per query.
    pub fn prepare(&self, c: JointConditioning) -> Result<JointContext> {
        let b = c.scene.dim(0)?;
        let scene = self
            .scene_proj
            .forward(&self.scene_norm.forward(c.scene)?)?;
        let lang = self
            .scene_proj
            .forward(&self.scene_norm.forward(c.language)?)?;
        let action = self
            .action_proj
            .forward(&self.action_norm.forward(&c.action.features)?)?;
        let positions = c.action.positions.detach();
        let kv = geometric_context(
            &self.blocks,
            &self.rope,
            (&scene, c.scene_positions, c.scene_valid),
            (&action, &positions),
            &lang,
        )?;
        let cond = self
            .proprio_cond
            .forward(&c.proprio.reshape((b, self.arms * PROPRIO_DIM))?)?;
        Ok(JointContext {
            kv,
            cond,
            positions,
        })
    }

    /// Velocity of normalised joints `x: (B, T, 7)` at flow times `tau: (B,)`.
    pub fn velocity(&self, x: &Tensor, tau: &Tensor, ctx: &JointContext) -> Result<Tensor> {
        let (_, t, j) = x.dims3()?;
        if t != self.tokens || j != JOINTS_PER_ARM {
            candle_core::bail!(
                "noisy joints must be (B, {}, {JOINTS_PER_ARM}), got {:?}",
                self.tokens,
                x.dims()
            );
        }
        let tables = self.rope.tables(&ctx.positions)?;
        let temb = flow::sinusoidal_embedding(tau, self.cfg.hidden_dim)?.to_dtype(x.dtype())?;
        let cond = (self.time_mlp.forward(&temb)? + &ctx.cond)?;
        // Each token starts from its noisy joints, its chunk step and the flow time (with
        // proprioception), as in the action denoiser.
        let mut h = self
            .joint_in
            .forward(x)?
            .broadcast_add(&self.step_embed.unsqueeze(0)?)?
            .broadcast_add(&cond.unsqueeze(1)?)?;
        for (blk, kv) in self.blocks.iter().zip(&ctx.kv) {
            h = blk.forward(&h, &tables, kv, &cond)?;
        }
        self.head.forward(&self.out_norm.forward(&h)?)
    }

    /// Rectified-flow loss `‖v_θ - v*‖²` for normalised target joints `(B, T, 7)`.
    pub fn loss(
        &self,
        target: &Tensor,
        noise: &Tensor,
        tau: &Tensor,
        ctx: &JointContext,
    ) -> Result<Tensor> {
        let x = flow::interpolate(noise, target, tau)?;
        let v = self.velocity(&x, tau, ctx)?;
        (v - flow::target_velocity(noise, target)?)?
            .sqr()?
            .sum(D::Minus1)?
            .mean_all()
    }

    /// Euler-samples normalised joints from `noise: (B, T, 7)`.
    pub fn sample(&self, noise: &Tensor, ctx: &JointContext, steps: usize) -> Result<Tensor> {
        flow::euler_sample(noise, steps, |x, tau| self.velocity(x, tau, ctx))
    }
}
