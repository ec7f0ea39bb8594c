//! Florence-2 encoder hyper-parameters: the DaViT vision tower, the image projector and the BART
//! text encoder, with the published `base` / `large` values and a `tiny` preset for CPU tests.

use serde::{Deserialize, Serialize};

/// DaViT vision tower and image projector (`vision_config` of the Hugging Face checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DavitConfig {
    /// Input channels (3, RGB).
    pub in_chans: usize,
    /// Channel width of each of the 4 stages.
    pub dim_embed: Vec<usize>,
    /// Heads of the spatial window attention per stage.
    pub num_heads: Vec<usize>,
    /// Channel groups of the channel attention per stage.
    pub num_groups: Vec<usize>,
    /// Spatial+channel block pairs per stage.
    pub depths: Vec<usize>,
    /// Kernel size of each stage's convolutional embedding.
    pub patch_size: Vec<usize>,
    /// Stride of each stage's convolutional embedding.
    pub patch_stride: Vec<usize>,
    /// Zero padding of each stage's convolutional embedding.
    pub patch_padding: Vec<usize>,
    /// Whether the embedding's LayerNorm runs before (true) or after (false) its convolution.
    pub patch_prenorm: Vec<bool>,
    /// Side of the square spatial attention window, in tokens.
    pub window_size: usize,
    /// FFN hidden width as a multiple of the stage width.
    pub mlp_ratio: f64,
    /// Width of the projected image tokens (the text encoder's `d_model`).
    pub projection_dim: usize,
    /// Rows / columns of the learned 2D image position embedding.
    pub max_pos_embeddings: usize,
    /// Frames covered by the cosine visual temporal embedding.
    pub max_temporal_embeddings: usize,
}

/// BART encoder (`text_config` of the Hugging Face checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BartEncoderConfig {
    /// Token vocabulary (51 289 for the released tokenizer).
    pub vocab_size: usize,
    /// Hidden width.
    pub d_model: usize,
    /// Post-LN encoder layers.
    pub encoder_layers: usize,
    /// Attention heads per layer.
    pub encoder_attention_heads: usize,
    /// FFN hidden width.
    pub encoder_ffn_dim: usize,
    /// Learned positions (the table holds 2 more: BART's offset).
    pub max_position_embeddings: usize,
    /// Multiply token embeddings by `sqrt(d_model)` (false for Florence-2).
    pub scale_embedding: bool,
}

/// Everything the Florence-2 encoder needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Florence2Config {
    /// Side of the square input image in pixels (768 for the released models).
    pub image_size: usize,
    /// Vision tower and projector.
    pub vision: DavitConfig,
    /// Text encoder.
    pub text: BartEncoderConfig,
    /// LayerNorm epsilon used everywhere (PyTorch default 1e-5).
    pub layer_norm_eps: f64,
}

impl Florence2Config {
    fn davit(dims: [usize; 4], heads: [usize; 4], projection_dim: usize) -> DavitConfig {
        DavitConfig {
            in_chans: 3,
            dim_embed: dims.to_vec(),
            num_heads: heads.to_vec(),
            num_groups: heads.to_vec(),
            depths: vec![1, 1, 9, 1],
            patch_size: vec![7, 3, 3, 3],
            patch_stride: vec![4, 2, 2, 2],
            patch_padding: vec![3, 1, 1, 1],
            patch_prenorm: vec![false, true, true, true],
            window_size: 12,
            mlp_ratio: 4.0,
            projection_dim,
            max_pos_embeddings: 50,
            max_temporal_embeddings: 100,
        }
    }

    /// `microsoft/Florence-2-base` (0.23 B): DaViT 128…1024, 6 encoder layers of width 768.
    pub fn base() -> Self {
        Self {
            image_size: 768,
            vision: Self::davit([128, 256, 512, 1024], [4, 8, 16, 32], 768),
            text: BartEncoderConfig {
                vocab_size: 51289,
                d_model: 768,
                encoder_layers: 6,
                encoder_attention_heads: 12,
                encoder_ffn_dim: 3072,
                max_position_embeddings: 1024,
                scale_embedding: false,
            },
            layer_norm_eps: 1e-5,
        }
    }

    /// `microsoft/Florence-2-large` (0.77 B): DaViT 256…2048, 12 encoder layers of width 1024.
    pub fn large() -> Self {
        Self {
            image_size: 768,
            vision: Self::davit([256, 512, 1024, 2048], [8, 16, 32, 64], 1024),
            text: BartEncoderConfig {
                vocab_size: 51289,
                d_model: 1024,
                encoder_layers: 12,
                encoder_attention_heads: 16,
                encoder_ffn_dim: 4096,
                max_position_embeddings: 1024,
                scale_embedding: false,
            },
            layer_norm_eps: 1e-5,
        }
    }

    /// A few-hundred-kilobyte model of the same structure for CPU tests and the demo: 192 px
    /// input → 6×6 patches (+1 pooled token), window 4 (so the last stage exercises padding),
    /// depths [1, 1, 2, 1], width 32, 2 encoder layers.
    pub fn tiny() -> Self {
        Self {
            image_size: 192,
            vision: DavitConfig {
                depths: vec![1, 1, 2, 1],
                window_size: 4,
                max_pos_embeddings: 8,
                max_temporal_embeddings: 4,
                ..Self::davit([8, 16, 24, 32], [1, 2, 3, 4], 32)
            },
            text: BartEncoderConfig {
                vocab_size: 320,
                d_model: 32,
                encoder_layers: 2,
                encoder_attention_heads: 4,
                encoder_ffn_dim: 64,
                max_position_embeddings: 64,
                scale_embedding: false,
            },
            layer_norm_eps: 1e-5,
        }
    }

    /// The simulated station's Florence-2: [`Florence2Config::tiny`]'s widths at 384 px, so the
    /// last stage is a 12×12 patch grid (a 640×480 view's patches are 53×40 px, about one 4 cm
    /// block on the table) instead of 6×6, with room for its 145 image tokens and an
    /// instruction in the encoder's positions.
    pub fn sim() -> Self {
        let tiny = Self::tiny();
        Self {
            image_size: 384,
            vision: DavitConfig {
                max_pos_embeddings: 12,
                ..tiny.vision
            },
            text: BartEncoderConfig {
                max_position_embeddings: 256,
                ..tiny.text
            },
            ..tiny
        }
    }

    /// Side of each stage's token grid, from the convolution arithmetic.
    pub fn stage_grids(&self) -> Vec<usize> {
        let v = &self.vision;
        let mut side = self.image_size;
        (0..v.dim_embed.len())
            .map(|i| {
                side = (side + 2 * v.patch_padding[i] - v.patch_size[i]) / v.patch_stride[i] + 1;
                side
            })
            .collect()
    }

    /// Side of the final patch grid (24 for 768 px inputs).
    pub fn patch_grid(&self) -> usize {
        *self.stage_grids().last().expect("DaViT has stages")
    }

    /// Image tokens the encoder produces: the pooled token plus `patch_grid()²` patches.
    pub fn num_image_tokens(&self) -> usize {
        1 + self.patch_grid() * self.patch_grid()
    }

    /// Width `D` of image tokens and encoder states.
    pub fn hidden_size(&self) -> usize {
        self.text.d_model
    }

    /// The same model with its last DaViT stage at twice the resolution (its convolution
    /// embedding at stride 1 instead of 2): a patch grid of `2·patch_grid()` per side, so a
    /// scene token covers a quarter of the image area and is lifted from a quarter of the
    /// pixels. The position tables grow to hold the grid and its image tokens with room for
    /// an instruction. Weights of one are not weights of the other.
    pub fn with_fine_last_stage(mut self) -> Self {
        let last = self.vision.patch_stride.len() - 1;
        if self.vision.patch_stride[last] != 2 {
            return self;
        }
        self.vision.patch_stride[last] = 1;
        let grid = self.patch_grid();
        self.vision.max_pos_embeddings = self.vision.max_pos_embeddings.max(grid);
        self.text.max_position_embeddings =
            self.text.max_position_embeddings.max(1 + grid * grid + 64);
        self
    }

    /// Side of the square input image in pixels.
    pub fn image_size(&self) -> usize {
        self.image_size
    }

    /// Checks the internal consistency a model build relies on.
    pub fn validate(&self) -> Result<(), String> {
        let v = &self.vision;
        let n = v.dim_embed.len();
        if n == 0 {
            return Err("vision.dim_embed is empty".into());
        }
        for (name, len) in [
            ("num_heads", v.num_heads.len()),
            ("num_groups", v.num_groups.len()),
            ("depths", v.depths.len()),
            ("patch_size", v.patch_size.len()),
            ("patch_stride", v.patch_stride.len()),
            ("patch_padding", v.patch_padding.len()),
            ("patch_prenorm", v.patch_prenorm.len()),
        ] {
            if len != n {
                return Err(format!(
                    "vision.{name} has {len} entries, dim_embed has {n}"
                ));
            }
        }
        for i in 0..n {
            if !v.dim_embed[i].is_multiple_of(v.num_heads[i])
                || !v.dim_embed[i].is_multiple_of(v.num_groups[i])
            {
                return Err(format!(
                    "stage {i}: width {} not divisible by heads {} / groups {}",
                    v.dim_embed[i], v.num_heads[i], v.num_groups[i]
                ));
            }
        }
        if !self
            .text
            .d_model
            .is_multiple_of(self.text.encoder_attention_heads)
        {
            return Err(format!(
                "text.d_model {} not divisible by {} heads",
                self.text.d_model, self.text.encoder_attention_heads
            ));
        }
        if v.projection_dim != self.text.d_model {
            return Err(format!(
                "vision.projection_dim {} differs from text.d_model {}",
                v.projection_dim, self.text.d_model
            ));
        }
        if self.patch_grid() > v.max_pos_embeddings {
            return Err(format!(
                "patch grid {} exceeds the {} learned image positions",
                self.patch_grid(),
                v.max_pos_embeddings
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn released_models_see_24x24_patches_and_577_tokens() {
        for cfg in [Florence2Config::base(), Florence2Config::large()] {
            assert_eq!(cfg.stage_grids(), vec![192, 96, 48, 24]);
            assert_eq!(cfg.patch_grid(), 24);
            assert_eq!(cfg.num_image_tokens(), 577);
            cfg.validate().unwrap();
        }
        assert_eq!(Florence2Config::base().hidden_size(), 768);
        assert_eq!(Florence2Config::large().hidden_size(), 1024);
        let tiny = Florence2Config::tiny();
        assert_eq!(tiny.patch_grid(), 6);
        tiny.validate().unwrap();
        let sim = Florence2Config::sim();
        assert_eq!(sim.patch_grid(), 12);
        assert_eq!(sim.num_image_tokens(), 145);
        sim.validate().unwrap();
    }

    #[test]
    fn round_trips_through_json_and_rejects_mismatched_widths() {
        let cfg = Florence2Config::large();
        let back: Florence2Config =
            serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        let mut bad = Florence2Config::tiny();
        bad.vision.projection_dim = 48;
        assert!(bad.validate().unwrap_err().contains("projection_dim"));
    }
}
