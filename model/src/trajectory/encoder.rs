//! 3D scene trajectory encoder: point tokens `h⁽⁰⁾ = MLP([q̃; u; x])` refined by local
//! geometry-aware attention over a kNN graph with a learned relative-position bias.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::attention::MultiHeadAttention;
use super::geometry::KnnGraph;
use crate::layers::{LayerNorm, Linear, Mlp, layer_norm, linear, linear_no_bias};

/// Hidden width of the relative-position bias MLP `b(q̃_j − q̃_i)`.
const REL_BIAS_HIDDEN: usize = 32;
const LN_EPS: f64 = 1e-5;

/// One local attention layer: `h ← h + Σ_j α_ij W_v h_j` (pre-LN, output projection),
/// followed by a pre-LN feed-forward.
#[derive(Clone, Debug)]
struct LocalAttentionLayer {
    norm_attn: LayerNorm,
    attn: MultiHeadAttention,
    bias_fc1: Linear,
    // No bias: a per-head constant would not change the softmax and would get no gradient.
    bias_fc2: Linear,
    norm_ffn: LayerNorm,
    ffn: Mlp,
}

impl LocalAttentionLayer {
    fn new(dim: usize, heads: usize, ffn_mult: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm_attn: layer_norm(dim, LN_EPS, vb.pp("norm_attn"))?,
            attn: MultiHeadAttention::new(dim, dim, heads, vb.pp("attn"))?,
            bias_fc1: linear(3, REL_BIAS_HIDDEN, vb.pp("rel_bias.fc1"))?,
            bias_fc2: linear_no_bias(REL_BIAS_HIDDEN, heads, vb.pp("rel_bias.fc2"))?,
            norm_ffn: layer_norm(dim, LN_EPS, vb.pp("norm_ffn"))?,
            ffn: Mlp::new(dim, dim * ffn_mult, dim, vb.pp("ffn"))?,
        })
    }

    fn forward(&self, h: &Tensor, graph: &KnnGraph) -> Result<Tensor> {
        let (b, n, c) = h.dims3()?;
        let k = graph.k;
        let heads = self.attn.heads();
        // b(q̃_j − q̃_i): (B, N, k, 3) → (B·N, heads, 1, k).
        let bias = self
            .bias_fc2
            .forward(&self.bias_fc1.forward(&graph.offsets)?.silu()?)?
            .reshape((b * n, k, heads))?
            .transpose(1, 2)?
            .unsqueeze(2)?;
        let x = self.norm_attn.forward(h)?.reshape((b * n, c))?;
        let neighbours = x.index_select(&graph.index, 0)?.reshape((b * n, k, c))?;
        let attended = self
            .attn
            .forward(&x.unsqueeze(1)?, &neighbours, Some(&bias))?
            .reshape((b, n, c))?;
        let h = (h + attended)?;
        let f = self.ffn.forward(&self.norm_ffn.forward(&h)?)?;
        h + f
    }
}

/// Encoder producing the task-conditioned scene tokens `c_i`.
#[derive(Clone, Debug)]
pub struct TrajectoryEncoder {
    input: Mlp,
    layers: Vec<LocalAttentionLayer>,
    norm_out: LayerNorm,
}

impl TrajectoryEncoder {
    /// Encoder of width `dim` over VLM features of width `vlm_dim`.
    pub fn new(
        dim: usize,
        layers: usize,
        heads: usize,
        ffn_mult: usize,
        vlm_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            input: Mlp::new(3 + 2 + vlm_dim, dim, dim, vb.pp("input"))?,
            layers: (0..layers)
                .map(|l| {
                    LocalAttentionLayer::new(dim, heads, ffn_mult, vb.pp(format!("layers.{l}")))
                })
                .collect::<Result<_>>()?,
            norm_out: layer_norm(dim, LN_EPS, vb.pp("norm_out"))?,
        })
    }

    /// `centred (B,N,3)`, `uv (B,N,2)`, sampled descriptors `x (B,N,D_vlm)` → `c (B,N,C)`.
    pub fn forward(
        &self,
        centred: &Tensor,
        uv: &Tensor,
        descriptors: &Tensor,
        graph: &KnnGraph,
    ) -> Result<Tensor> {
        let input = Tensor::cat(&[centred, uv, descriptors], 2)?;
        let mut h = self.input.forward(&input)?;
        for layer in &self.layers {
            h = layer.forward(&h, graph)?;
        }
        self.norm_out.forward(&h)
    }
}
