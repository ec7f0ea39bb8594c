//! The Florence-2 encoder (vision tower, image projector, BART encoder) in candle, loadable from
//! the `model.safetensors` of `microsoft/Florence-2-base` / `-large`.
//!
//! GeomVLA uses Florence-2 as its vision-language backbone: [`Florence2Encoder::encode_image`]
//! gives one pooled token and `G×G` patch tokens per image, [`Florence2Encoder::embed_text`] the
//! instruction's token embeddings, and [`Florence2Encoder::encode`] runs the BART encoder over
//! `[image tokens; text embeddings]`. Everything is built from differentiable ops; numerics and
//! gradients match the `transformers` reference (tests/florence2_parity.rs).
//!
//! ```no_run
//! use candle_core::{Device, Tensor};
//! use geomvla_model::florence2::{
//!     Florence2Config, load_encoder, load_tokenizer, preprocess_image, tokenize,
//! };
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dev = Device::Cpu;
//! let cfg = Florence2Config::base();
//! let enc = load_encoder("Florence-2-base/model.safetensors", &cfg, &dev)?;
//! let tok = load_tokenizer("Florence-2-base/tokenizer.json")?;
//! let (w, h) = (640u32, 480u32);
//! let rgb = vec![128u8; (w * h * 3) as usize];
//! let px = preprocess_image(&rgb, w, h, cfg.image_size(), &dev)?.unsqueeze(0)?;
//! let image_tokens = enc.encode_image(&px)?; // (1, 577, 768)
//! let text = enc.embed_text(&tokenize(&tok, "pick up the red cube", &dev)?)?;
//! let states: Tensor = enc.encode(&image_tokens, &text)?; // (1, 577 + L, 768)
//! # let _ = states; Ok(()) }
//! ```

mod bart;
mod channel_attention;
mod config;
mod conv_embed;
mod davit;
mod depthwise;
mod preprocess;
mod projector;
mod weights;
mod window_attention;

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

pub use config::{BartEncoderConfig, DavitConfig, Florence2Config};
pub use preprocess::{
    IMAGENET_MEAN, IMAGENET_STD, pixels_from_resized, preprocess_image, resize_bicubic_rgb8,
};
pub use projector::temporal_embedding_row;
pub use weights::{
    Florence2LoadError, encoder_tensor_names, load_encoder, load_encoder_trainable, load_tokenizer,
    seeded_random_weights, tokenize,
};

/// Applies `linear` to the last axis of a tensor of any rank through one 2-D matmul: candle's
/// `Linear` on 3-D/4-D inputs takes a broadcast batched-matmul path that is ~1.5× slower on CPU.
pub(crate) fn linear_flat(linear: &candle_nn::Linear, x: &Tensor) -> Result<Tensor> {
    crate::layers::linear::linear_flat(x, linear.weight(), linear.bias())
}

/// Florence-2's encoder half.
#[derive(Clone, Debug)]
pub struct Florence2Encoder {
    cfg: Florence2Config,
    vision: davit::Davit,
    projector: projector::ImageProjector,
    text: bart::BartEncoder,
}

impl Florence2Encoder {
    /// Builds the encoder reading weights with the original checkpoint names from the root `vb`
    /// (`vision_tower.*`, `image_projection`, `image_proj_norm.*`, `image_pos_embed.*`,
    /// `language_model.model.{shared,encoder}.*`). With a `VarMap`-backed builder the weights
    /// are freshly initialised and trainable.
    pub fn new(cfg: &Florence2Config, vb: VarBuilder) -> Result<Self> {
        cfg.validate()
            .map_err(|e| candle_core::Error::Msg(format!("invalid Florence-2 config: {e}")))?;
        let eps = cfg.layer_norm_eps;
        Ok(Self {
            cfg: cfg.clone(),
            vision: davit::Davit::new(&cfg.vision, eps, vb.pp("vision_tower"))?,
            projector: projector::ImageProjector::new(cfg, vb.clone())?,
            text: bart::BartEncoder::new(&cfg.text, eps, vb.pp("language_model").pp("model"))?,
        })
    }

    /// `(B, 3, S, S)` normalised pixels → `(B, G, G, C)` DaViT features (before projection).
    pub fn vision_features(&self, pixel_values: &Tensor) -> Result<Tensor> {
        self.vision
            .forward_from(&self.vision_stem(pixel_values, 0)?, 0)
    }

    /// DaViT stages.
    pub fn vision_stages(&self) -> usize {
        self.vision.stages()
    }

    /// `(B, 3, S, S)` normalised pixels → the channel-last input of DaViT stage `k` (the
    /// output of its first `k` stages), to be finished by [`Self::encode_image_from`].
    pub fn vision_stem(&self, pixel_values: &Tensor, k: usize) -> Result<Tensor> {
        let (_, c, h, w) = pixel_values.dims4()?;
        let s = self.cfg.image_size;
        if c != 3 || h != s || w != s {
            candle_core::bail!("expected pixel values (B, 3, {s}, {s}), got (_, {c}, {h}, {w})");
        }
        self.vision.forward_until(pixel_values, k)
    }

    /// [`Self::encode_image`] from the input of DaViT stage `k` ([`Self::vision_stem`]).
    pub fn encode_image_from(&self, stem: &Tensor, k: usize) -> Result<Tensor> {
        self.projector.forward(&self.vision.forward_from(stem, k)?)
    }

    /// `(B, 3, S, S)` normalised pixels → `(B, 1+P, D)`: pooled token first, then P patch
    /// tokens row-major.
    pub fn encode_image(&self, pixel_values: &Tensor) -> Result<Tensor> {
        self.projector.forward(&self.vision_features(pixel_values)?)
    }

    /// `(B, L)` u32 token ids → `(B, L, D)` text embeddings (before the encoder).
    pub fn embed_text(&self, input_ids: &Tensor) -> Result<Tensor> {
        self.text.embed(input_ids)
    }

    /// BART encoder over the concatenation `[image_tokens; text_embeds]` → `(B, N+L, D)`.
    /// Every token is attended (no padding mask).
    pub fn encode(&self, image_tokens: &Tensor, text_embeds: &Tensor) -> Result<Tensor> {
        let joint = Tensor::cat(&[image_tokens, text_embeds], 1)?;
        self.text.forward(&joint, None)
    }

    /// As [`Self::encode`] for a batch of padded instructions: `text_mask` `(B, L)` is 1 for
    /// real text tokens and 0 for padding (any dtype); image tokens are always attended.
    pub fn encode_masked(
        &self,
        image_tokens: &Tensor,
        text_embeds: &Tensor,
        text_mask: &Tensor,
    ) -> Result<Tensor> {
        let (b, n, _) = image_tokens.dims3()?;
        let image_mask = Tensor::ones((b, n), text_embeds.dtype(), text_embeds.device())?;
        let mask = Tensor::cat(&[image_mask, text_mask.to_dtype(text_embeds.dtype())?], 1)?;
        let joint = Tensor::cat(&[image_tokens, text_embeds], 1)?;
        self.text.forward(&joint, Some(&mask))
    }

    /// The configuration the encoder was built with.
    pub fn config(&self) -> &Florence2Config {
        &self.cfg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    #[test]
    fn tiny_encoder_shapes_and_gradients_reach_every_stage() -> Result<()> {
        let dev = Device::Cpu;
        let cfg = Florence2Config::tiny();
        let varmap = VarMap::new();
        let enc = Florence2Encoder::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
        let s = cfg.image_size();
        let px = Tensor::randn(0f32, 1.0, (2, 3, s, s), &dev)?;
        let img = enc.encode_image(&px)?;
        assert_eq!(img.dims(), &[2, 37, cfg.hidden_size()]);
        let ids = Tensor::new(&[[0u32, 5, 9, 2], [0, 7, 7, 2]], &dev)?;
        let txt = enc.embed_text(&ids)?;
        assert_eq!(txt.dims(), &[2, 4, 32]);
        let out = enc.encode(&img, &txt)?;
        assert_eq!(out.dims(), &[2, 41, 32]);
        let grads = out.sqr()?.sum_all()?.backward()?;
        let data = varmap.data().lock().unwrap();
        for name in [
            "vision_tower.convs.0.proj.weight",
            "vision_tower.blocks.0.0.spatial_block.conv1.fn.dw.weight",
            "vision_tower.blocks.2.1.channel_block.channel_attn.fn.qkv.weight",
            "image_projection",
            "image_pos_embed.row_embeddings.weight",
            "language_model.model.shared.weight",
            "language_model.model.encoder.layers.0.self_attn.q_proj.weight",
        ] {
            let var: &Var = data.get(name).unwrap_or_else(|| panic!("no var {name}"));
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("no grad {name}"));
            let norm = g.abs()?.sum_all()?.to_scalar::<f32>()?;
            assert!(norm > 0.0, "zero gradient for {name}");
        }
        Ok(())
    }

    #[test]
    fn rejects_wrong_image_size_and_out_of_vocab_ids() -> Result<()> {
        let dev = Device::Cpu;
        let cfg = Florence2Config::tiny();
        let varmap = VarMap::new();
        let enc = Florence2Encoder::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
        let px = Tensor::zeros((1, 3, 64, 64), DType::F32, &dev)?;
        let err = enc.encode_image(&px).unwrap_err().to_string();
        assert!(err.contains("192"), "{err}");
        let ids = Tensor::new(&[[320u32]], &dev)?;
        let err = enc.embed_text(&ids).unwrap_err().to_string();
        assert!(err.contains("vocabulary"), "{err}");
        Ok(())
    }
}
