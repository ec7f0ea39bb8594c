//! Florence-2's text side: the BART token embedding, learned positions (offset 2),
//! `layernorm_embedding` and post-LN encoder layers with GELU FFNs
//! (`language_model.model.encoder.*`).

use candle_core::{Module, Result, Tensor};
use candle_nn::{Embedding, Init, Linear, VarBuilder, linear};

use super::config::BartEncoderConfig;
use super::linear_flat;
use crate::layers::{
    LayerNorm, gelu_erf, layer_norm, merge_heads, scaled_dot_product_attention, split_heads,
};

/// BART's learned positions are stored with two extra leading rows.
const POSITION_OFFSET: usize = 2;
/// Score added for padded keys: `exp` of it underflows to exactly 0, as with PyTorch's
/// `finfo.min` mask.
const MASKED: f64 = 1e9;

/// One post-LN encoder layer.
#[derive(Clone, Debug)]
struct EncoderLayer {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    self_attn_layer_norm: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    final_layer_norm: LayerNorm,
    heads: usize,
}

impl EncoderLayer {
    fn new(cfg: &BartEncoderConfig, eps: f64, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        let attn = vb.pp("self_attn");
        Ok(Self {
            q_proj: linear(d, d, attn.pp("q_proj"))?,
            k_proj: linear(d, d, attn.pp("k_proj"))?,
            v_proj: linear(d, d, attn.pp("v_proj"))?,
            out_proj: linear(d, d, attn.pp("out_proj"))?,
            self_attn_layer_norm: layer_norm(d, eps, vb.pp("self_attn_layer_norm"))?,
            fc1: linear(d, cfg.encoder_ffn_dim, vb.pp("fc1"))?,
            fc2: linear(cfg.encoder_ffn_dim, d, vb.pp("fc2"))?,
            final_layer_norm: layer_norm(d, eps, vb.pp("final_layer_norm"))?,
            heads: cfg.encoder_attention_heads,
        })
    }

    /// `bias`: additive `(B, 1, 1, N)` key mask, or none when every token is real.
    fn forward(&self, x: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let hd = x.dim(2)? / self.heads;
        let q = split_heads(&linear_flat(&self.q_proj, x)?, self.heads)?;
        let k = split_heads(&linear_flat(&self.k_proj, x)?, self.heads)?;
        let v = split_heads(&linear_flat(&self.v_proj, x)?, self.heads)?;
        let attn = scaled_dot_product_attention(&q, &k, &v, bias, (hd as f64).powf(-0.5))?;
        let x = (x + linear_flat(&self.out_proj, &merge_heads(&attn)?)?)?;
        let x = self.self_attn_layer_norm.forward(&x)?;
        let ffn = linear_flat(&self.fc2, &gelu_erf(&linear_flat(&self.fc1, &x)?)?)?;
        self.final_layer_norm.forward(&(x + ffn)?)
    }
}

/// Token embedding (`language_model.model.shared`) and the BART encoder.
#[derive(Clone, Debug)]
pub struct BartEncoder {
    shared: Embedding,
    embed_scale: f64,
    /// `(max_positions + 2, D)`.
    embed_positions: Tensor,
    layernorm_embedding: LayerNorm,
    layers: Vec<EncoderLayer>,
}

impl BartEncoder {
    /// Reads `shared.weight` and `encoder.*` under `vb` (the `language_model.model` prefix).
    pub fn new(cfg: &BartEncoderConfig, eps: f64, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        let normal = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        let shared = vb
            .pp("shared")
            .get_with_hints((cfg.vocab_size, d), "weight", normal)?;
        let enc = vb.pp("encoder");
        let embed_positions = enc.pp("embed_positions").get_with_hints(
            (cfg.max_position_embeddings + POSITION_OFFSET, d),
            "weight",
            normal,
        )?;
        let layers = (0..cfg.encoder_layers)
            .map(|i| EncoderLayer::new(cfg, eps, enc.pp("layers").pp(i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            shared: Embedding::new(shared, d),
            embed_scale: if cfg.scale_embedding {
                (d as f64).sqrt()
            } else {
                1.0
            },
            embed_positions,
            layernorm_embedding: layer_norm(d, eps, enc.pp("layernorm_embedding"))?,
            layers,
        })
    }

    /// `(B, L)` u32 ids → `(B, L, D)` token embeddings.
    pub fn embed(&self, input_ids: &Tensor) -> Result<Tensor> {
        let vocab = self.shared.embeddings().dim(0)?;
        let max_id = input_ids.flatten_all()?.max(0)?.to_scalar::<u32>()? as usize;
        if max_id >= vocab {
            candle_core::bail!("token id {max_id} is outside the {vocab}-token vocabulary");
        }
        let e = self.shared.forward(input_ids)?;
        if self.embed_scale == 1.0 {
            Ok(e)
        } else {
            e * self.embed_scale
        }
    }

    /// `(B, N, D)` input embeddings → `(B, N, D)` encoder states. `key_mask` `(B, N)` is 1 for
    /// real tokens and 0 for padding, which no token attends to.
    pub fn forward(&self, inputs_embeds: &Tensor, key_mask: Option<&Tensor>) -> Result<Tensor> {
        let (b, n, _) = inputs_embeds.dims3()?;
        let max = self.embed_positions.dim(0)? - POSITION_OFFSET;
        if n > max {
            candle_core::bail!("sequence of {n} tokens exceeds the {max} learned text positions");
        }
        let pos = self.embed_positions.narrow(0, POSITION_OFFSET, n)?;
        let mut x = self
            .layernorm_embedding
            .forward(&inputs_embeds.broadcast_add(&pos)?)?;
        let bias = match key_mask {
            Some(m) => {
                if m.dims() != [b, n] {
                    candle_core::bail!("key mask {:?} does not match ({b}, {n}) tokens", m.dims());
                }
                let keep = m.to_dtype(inputs_embeds.dtype())?;
                Some(((keep - 1.0)? * MASKED)?.reshape((b, 1, 1, n))?)
            }
            None => None,
        };
        for layer in &self.layers {
            x = layer.forward(&x, bias.as_ref())?;
        }
        Ok(x)
    }
}
