//! DaViT, Florence-2's vision tower: four stages of a strided convolutional embedding followed by
//! pairs of spatial-window-attention and channel-attention blocks.
//!
//! Tokens stay channel-last, `(B, H, W, C)`, between blocks. Weight names follow the original
//! `microsoft/Florence-2-*` checkpoints (`convs.{i}.proj`, `blocks.{i}.{j}.spatial_block
//! .window_attn.fn.qkv`, …). Every op here has a backward pass in candle 0.11, except the
//! fused attention kernels, which run only where nothing tracks a gradient.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use super::channel_attention::fused_channel_attention;
use super::config::DavitConfig;
use super::conv_embed::conv2d_channel_last;
use super::depthwise::DepthwiseConv;
use super::linear_flat;
use super::window_attention::fused_window_attention;
use crate::layers::fast_path::untracked_f32_cpu;
use crate::layers::{
    LayerNorm, layer_norm, linear_gelu, linear_residual, merge_heads, scaled_dot_product_attention,
};
use crate::profile::time;

/// Whether `x` and both layers' weights and biases track no gradient (f32 on the CPU): the
/// fused attention kernels, which have no backward pass, may run.
fn untracked(x: &Tensor, qkv: &Linear, proj: &Linear) -> bool {
    let mut ts = vec![x, qkv.weight(), proj.weight()];
    ts.extend(qkv.bias());
    ts.extend(proj.bias());
    untracked_f32_cpu(&ts)
}

/// Profile kind of the layout copies (padding, window partition and merge, head splits).
const COPIES: &str = "copies (pad, windows, heads)";

/// Two-layer GELU MLP (`ffn.fn.net.fc1` / `fc2`).
#[derive(Clone, Debug)]
struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    fn new(dim: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: linear(dim, hidden, vb.pp("fc1"))?,
            fc2: linear(hidden, dim, vb.pp("fc2"))?,
        })
    }
}

impl Mlp {
    /// `residual + fc2(gelu(fc1(x)))`: the GELU and the add fused into the linears where
    /// nothing needs a gradient ([`linear_gelu`], [`linear_residual`]).
    fn forward_residual(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        let hidden = linear_gelu(x, self.fc1.weight(), self.fc1.bias())?;
        linear_residual(&hidden, self.fc2.weight(), self.fc2.bias(), residual)
    }
}

/// Multi-head self-attention inside non-overlapping `window×window` token windows. The grid is
/// zero-padded on the right/bottom to a multiple of the window and, as in the reference, the
/// padded tokens take part in the attention unmasked.
#[derive(Clone, Debug)]
struct WindowAttention {
    qkv: Linear,
    proj: Linear,
    heads: usize,
    window: usize,
}

impl WindowAttention {
    fn new(dim: usize, heads: usize, window: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            qkv: linear(dim, 3 * dim, vb.pp("qkv"))?,
            proj: linear(dim, dim, vb.pp("proj"))?,
            heads,
            window,
        })
    }

    /// `residual + attn(x)`, `(B, H, W, C)`: the fused kernel where nothing needs a
    /// gradient, the composed ops otherwise.
    fn forward_residual(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        if untracked(x, &self.qkv, &self.proj) {
            self.forward_fused(x, residual)
        } else {
            let y = self.forward_composed(x)?;
            time("residual adds", || residual + y)
        }
    }

    /// `qkv` on the unpadded grid, then [`fused_window_attention`] and the projection with
    /// the residual added in.
    fn forward_fused(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        let c3 = 3 * x.dim(3)?;
        let bias = match self.qkv.bias() {
            Some(b) => b.clone(),
            None => Tensor::zeros(c3, DType::F32, x.device())?,
        };
        let qkv = linear_flat(&self.qkv, x)?;
        let out = time("window attention", || {
            fused_window_attention(&qkv, &bias, self.window, self.heads)
        })?;
        linear_residual(&out, self.proj.weight(), self.proj.bias(), residual)
    }

    /// Pad, partition into windows, attend per window and head, merge (what the reference
    /// does; differentiable).
    fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let ws = self.window;
        let pad_b = (ws - h % ws) % ws;
        let pad_r = (ws - w % ws) % ws;
        let (hp, wp) = (h + pad_b, w + pad_r);
        let (nh, nw) = (hp / ws, wp / ws);
        let windows = time(COPIES, || {
            x.pad_with_zeros(1, 0, pad_b)?
                .pad_with_zeros(2, 0, pad_r)?
                .reshape((b, nh, ws, nw, ws, c))?
                .permute((0, 1, 3, 2, 4, 5))?
                .contiguous()?
                .reshape((b * nh * nw, ws * ws, c))
        })?;
        let n = ws * ws;
        let hd = c / self.heads;
        let qkv = linear_flat(&self.qkv, &windows)?;
        let qkv = time(COPIES, || {
            qkv.reshape((b * nh * nw, n, 3, self.heads, hd))?
                .permute((2, 0, 3, 1, 4))?
                .contiguous()
        })?;
        let (q, k, v) = (qkv.get(0)?, qkv.get(1)?, qkv.get(2)?);
        let out = scaled_dot_product_attention(&q, &k, &v, None, (hd as f64).powf(-0.5))?;
        let merged = time(COPIES, || merge_heads(&out))?;
        let out = linear_flat(&self.proj, &merged)?;
        time(COPIES, || {
            out.reshape((b, nh, nw, ws, ws, c))?
                .permute((0, 1, 3, 2, 4, 5))?
                .contiguous()?
                .reshape((b, hp, wp, c))?
                .narrow(1, 0, h)?
                .narrow(2, 0, w)?
                .contiguous()
        })
    }
}

/// DaViT channel attention: every group of `C/G` channels attends over channels, with the
/// token axis as the feature axis (scale `N^-1/2`).
#[derive(Clone, Debug)]
struct ChannelAttention {
    qkv: Linear,
    proj: Linear,
    groups: usize,
}

impl ChannelAttention {
    fn new(dim: usize, groups: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            qkv: linear(dim, 3 * dim, vb.pp("qkv"))?,
            proj: linear(dim, dim, vb.pp("proj"))?,
            groups,
        })
    }

    /// `residual + attn(x)`, `(B, N, C)`: the fused kernel (the projection adding the
    /// residual) where nothing needs a gradient, the composed ops otherwise.
    fn forward_residual(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        if untracked(x, &self.qkv, &self.proj) {
            let qkv = linear_flat(&self.qkv, x)?;
            let out = time("channel attention", || {
                fused_channel_attention(&qkv, self.groups)
            })?;
            linear_residual(&out, self.proj.weight(), self.proj.bias(), residual)
        } else {
            let y = self.forward_composed(x)?;
            time("residual adds", || residual + y)
        }
    }

    /// Permute to `(3, B, G, C/G, N)`, attend, permute back (differentiable).
    fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, c) = x.dims3()?;
        let g = self.groups;
        // (3, B, G, C/G, N): channels are the "tokens", spatial positions the features.
        let qkv = linear_flat(&self.qkv, x)?;
        let qkv = time(COPIES, || {
            qkv.reshape((b, n, 3, g, c / g))?
                .permute((2, 0, 3, 4, 1))?
                .contiguous()
        })?;
        let (q, k, v) = (qkv.get(0)?, qkv.get(1)?, qkv.get(2)?);
        let out = scaled_dot_product_attention(&q, &k, &v, None, (n as f64).powf(-0.5))?;
        let out = time(COPIES, || {
            out.permute((0, 3, 1, 2))?.contiguous()?.reshape((b, n, c))
        })?;
        linear_flat(&self.proj, &out)
    }
}

/// Which attention a [`DavitBlock`] half uses.
#[derive(Clone, Debug)]
enum Mixer {
    Window(WindowAttention),
    Channel(ChannelAttention),
}

/// One half of a DaViT block: `x += dw(x); x += attn(norm(x)); x += dw(x); x += ffn(norm(x))`.
#[derive(Clone, Debug)]
struct DavitBlock {
    conv1: DepthwiseConv,
    norm1: LayerNorm,
    mixer: Mixer,
    conv2: DepthwiseConv,
    norm2: LayerNorm,
    ffn: Mlp,
}

impl DavitBlock {
    /// `vb` at `blocks.{i}.{j}.spatial_block` / `channel_block`; `attn` is `window_attn` or
    /// `channel_attn`.
    fn new(
        cfg: &DavitConfig,
        stage: usize,
        spatial: bool,
        eps: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        let dim = cfg.dim_embed[stage];
        let attn = if spatial {
            "window_attn"
        } else {
            "channel_attn"
        };
        let mixer = if spatial {
            Mixer::Window(WindowAttention::new(
                dim,
                cfg.num_heads[stage],
                cfg.window_size,
                vb.pp(attn).pp("fn"),
            )?)
        } else {
            Mixer::Channel(ChannelAttention::new(
                dim,
                cfg.num_groups[stage],
                vb.pp(attn).pp("fn"),
            )?)
        };
        let hidden = (dim as f64 * cfg.mlp_ratio) as usize;
        Ok(Self {
            conv1: DepthwiseConv::new(dim, 3, vb.pp("conv1").pp("fn").pp("dw"))?,
            norm1: layer_norm(dim, eps, vb.pp(attn).pp("norm"))?,
            mixer,
            conv2: DepthwiseConv::new(dim, 3, vb.pp("conv2").pp("fn").pp("dw"))?,
            norm2: layer_norm(dim, eps, vb.pp("ffn").pp("norm"))?,
            ffn: Mlp::new(dim, hidden, vb.pp("ffn").pp("fn").pp("net"))?,
        })
    }

    /// `(B, H, W, C)` → `(B, H, W, C)`. Where nothing needs a gradient each residual add is
    /// fused into the op before it (the depthwise kernel, the attention's and the MLP's last
    /// linear).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let x = self.conv1.forward_residual(x)?;
        let normed = self.norm1.forward(&x)?;
        let x = match &self.mixer {
            Mixer::Window(a) => a.forward_residual(&normed, &x)?,
            Mixer::Channel(a) => a
                .forward_residual(&normed.reshape((b, h * w, c))?, &x.reshape((b, h * w, c))?)?
                .reshape((b, h, w, c))?,
        };
        let x = self.conv2.forward_residual(&x)?;
        self.ffn.forward_residual(&self.norm2.forward(&x)?, &x)
    }
}

/// Strided convolutional embedding opening each stage, with its LayerNorm before (stages 1–3)
/// or after (stage 0) the convolution.
#[derive(Clone, Debug)]
struct ConvEmbed {
    weight: Tensor,
    bias: Tensor,
    norm: LayerNorm,
    pre_norm: bool,
    stride: usize,
    padding: usize,
}

impl ConvEmbed {
    fn new(cfg: &DavitConfig, stage: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let c_in = if stage == 0 {
            cfg.in_chans
        } else {
            cfg.dim_embed[stage - 1]
        };
        let c_out = cfg.dim_embed[stage];
        let k = cfg.patch_size[stage];
        let bound = 1.0 / ((c_in * k * k) as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let proj = vb.pp("proj");
        let weight = proj.get_with_hints((c_out, c_in, k, k), "weight", init)?;
        let bias = proj.get_with_hints(c_out, "bias", init)?;
        let pre_norm = cfg.patch_prenorm[stage];
        let norm_dim = if pre_norm { c_in } else { c_out };
        Ok(Self {
            weight,
            bias,
            norm: layer_norm(norm_dim, eps, vb.pp("norm"))?,
            pre_norm,
            stride: cfg.patch_stride[stage],
            padding: cfg.patch_padding[stage],
        })
    }

    /// `(B, H, W, C_in)` → `(B, H', W', C_out)`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = if self.pre_norm {
            self.norm.forward(x)?
        } else {
            x.clone()
        };
        let y = time("conv embed", || {
            conv2d_channel_last(&x, &self.weight, &self.bias, self.stride, self.padding)
        })?;
        if self.pre_norm {
            Ok(y)
        } else {
            self.norm.forward(&y)
        }
    }
}

/// The DaViT vision tower (`vision_tower.*`), without its unused classification norm/head.
#[derive(Clone, Debug)]
pub struct Davit {
    convs: Vec<ConvEmbed>,
    blocks: Vec<Vec<(DavitBlock, DavitBlock)>>,
}

impl Davit {
    /// Builds the tower reading weights under `vb` (the `vision_tower` prefix).
    pub fn new(cfg: &DavitConfig, eps: f64, vb: VarBuilder) -> Result<Self> {
        let mut convs = Vec::new();
        let mut blocks = Vec::new();
        for stage in 0..cfg.dim_embed.len() {
            convs.push(ConvEmbed::new(cfg, stage, eps, vb.pp("convs").pp(stage))?);
            let stage_vb = vb.pp("blocks").pp(stage);
            let pairs = (0..cfg.depths[stage])
                .map(|j| {
                    let vb = stage_vb.pp(j);
                    Ok((
                        DavitBlock::new(cfg, stage, true, eps, vb.pp("spatial_block"))?,
                        DavitBlock::new(cfg, stage, false, eps, vb.pp("channel_block"))?,
                    ))
                })
                .collect::<Result<Vec<_>>>()?;
            blocks.push(pairs);
        }
        Ok(Self { convs, blocks })
    }

    /// Stages.
    pub fn stages(&self) -> usize {
        self.convs.len()
    }

    /// `(B, 3, S, S)` normalised pixels → the channel-last `(B, H, W, C)` input of stage `k`
    /// (the output of stages `0..k`; `k = 0`: the pixels themselves).
    pub fn forward_until(&self, pixel_values: &Tensor, k: usize) -> Result<Tensor> {
        let x = pixel_values.permute((0, 2, 3, 1))?.contiguous()?;
        self.run_stages(x, 0..k)
    }

    /// The input of stage `k` ([`Self::forward_until`]) → `(B, G, G, C_last)` final-stage
    /// features: stages `k..`.
    pub fn forward_from(&self, x: &Tensor, k: usize) -> Result<Tensor> {
        self.run_stages(x.clone(), k..self.stages())
    }

    fn run_stages(&self, mut x: Tensor, stages: std::ops::Range<usize>) -> Result<Tensor> {
        if stages.end > self.stages() {
            candle_core::bail!("DaViT has {} stages, not {}", self.stages(), stages.end);
        }
        for stage in stages {
            x = self.convs[stage].forward(&x)?;
            for (spatial, channel) in &self.blocks[stage] {
                x = channel.forward(&spatial.forward(&x)?)?;
            }
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    #[test]
    fn window_attention_keeps_windows_independent_and_passes_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let attn = WindowAttention::new(4, 2, 2, vb)?;
        let x = Var::from_tensor(
            &Tensor::arange(0f32, 4.0 * 4.0 * 4.0, &dev)?
                .reshape((1, 4, 4, 4))?
                .cos()?,
        )?;
        let out = attn.forward_composed(x.as_tensor())?;
        // Changing a token in the top-left window leaves the bottom-right window unchanged.
        let bumped = x.as_tensor().slice_assign(
            &[0..1, 0..1, 0..1, 0..4],
            &Tensor::full(5f32, (1, 1, 1, 4), &dev)?,
        )?;
        let out2 = attn.forward_composed(&bumped)?;
        let br = |t: &Tensor| {
            t.narrow(1, 2, 2)?
                .narrow(2, 2, 2)?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        assert_eq!(br(&out)?, br(&out2)?);
        let tl = |t: &Tensor| {
            t.narrow(1, 0, 2)?
                .narrow(2, 0, 2)?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        assert_ne!(tl(&out)?, tl(&out2)?);
        let grads = out.sqr()?.sum_all()?.backward()?;
        let g = grads.get(x.as_tensor()).expect("input gradient");
        assert!(g.abs()?.sum_all()?.to_scalar::<f32>()? > 1e-4);
        Ok(())
    }

    /// The fused kernel gives the composed path's output on grids the window does not divide
    /// (padded tokens attend as the reference's zero-padded ones do), over two images and
    /// several heads, with and without a `qkv` bias.
    #[test]
    fn the_fused_window_attention_matches_the_composed_ops() -> Result<()> {
        let dev = Device::Cpu;
        for (h, w, window, heads, bias) in
            [(9, 11, 4, 3, true), (7, 7, 7, 2, true), (5, 6, 3, 1, false)]
        {
            let c = 6 * heads;
            let weights = |rows: usize, cols: usize, seed: f64| {
                Tensor::arange(0f32, (rows * cols) as f32, &dev)?
                    .reshape((rows, cols))?
                    .affine(0.37, seed)?
                    .sin()?
                    .affine(0.4, 0.0)
            };
            let qkv_b = bias
                .then(|| weights(1, 3 * c, 0.3))
                .transpose()?
                .map(|b| b.squeeze(0))
                .transpose()?;
            let attn = WindowAttention {
                qkv: Linear::new(weights(3 * c, c, 0.1)?, qkv_b),
                proj: Linear::new(weights(c, c, 0.7)?, Some(weights(1, c, 0.9)?.squeeze(0)?)),
                heads,
                window,
            };
            let x = Tensor::randn(0f32, 1.0, (2, h, w, c), &dev)?;
            let residual = Tensor::randn(0f32, 1.0, (2, h, w, c), &dev)?;
            let want = (&residual + attn.forward_composed(&x)?)?;
            let got = attn.forward_fused(&x, &residual)?;
            let err = (&got - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(
                err < 1e-5,
                "{h}×{w}, window {window}, {heads} heads: {err:e}"
            );
            // A tracked input takes the composed path.
            let v = Var::from_tensor(&x)?;
            let g = attn
                .forward_residual(v.as_tensor(), &residual)?
                .sum_all()?
                .backward()?;
            assert!(g.get(v.as_tensor()).is_some());
        }
        Ok(())
    }

    /// The fused channel attention gives the composed path's output over two images, with
    /// one and several groups.
    #[test]
    fn the_fused_channel_attention_matches_the_composed_ops() -> Result<()> {
        let dev = Device::Cpu;
        for (n, c, groups) in [(13, 12, 3), (20, 8, 1), (49, 32, 4)] {
            let w = |rows: usize, cols: usize, seed: f64| {
                Tensor::arange(0f32, (rows * cols) as f32, &dev)?
                    .reshape((rows, cols))?
                    .affine(0.29, seed)?
                    .cos()?
                    .affine(0.3, 0.0)
            };
            let attn = ChannelAttention {
                qkv: Linear::new(w(3 * c, c, 0.2)?, Some(w(1, 3 * c, 0.5)?.squeeze(0)?)),
                proj: Linear::new(w(c, c, 0.4)?, None),
                groups,
            };
            let x = Tensor::randn(0f32, 1.0, (2, n, c), &dev)?;
            let residual = Tensor::randn(0f32, 1.0, (2, n, c), &dev)?;
            let want = (&residual + attn.forward_composed(&x)?)?;
            let got = attn.forward_residual(&x, &residual)?;
            let err = (&got - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(
                err < 1e-5,
                "{n} tokens, {c} channels, {groups} groups: {err:e}"
            );
            let v = Var::from_tensor(&x)?;
            let g = attn
                .forward_residual(v.as_tensor(), &residual)?
                .sum_all()?
                .backward()?;
            assert!(g.get(v.as_tensor()).is_some());
        }
        Ok(())
    }
}
