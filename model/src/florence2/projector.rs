//! Florence-2's image projector: learned 2D position embedding and cosine temporal embedding on
//! the DaViT features, a spatially averaged token in front of the patch tokens, then
//! `image_projection` and `image_proj_norm`.

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::config::Florence2Config;
use crate::layers::{LayerNorm, layer_norm};

/// Row `t` of the sinusoidal visual temporal table `visual_temporal_embed.pos_idx_to_embed`:
/// even channels `sin(t·ω_i)`, odd channels `cos(t·ω_i)`, `ω_i = 10000^(-i/(C/2))`.
pub fn temporal_embedding_row(t: usize, dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let mut row = vec![0f32; dim];
    for i in 0..half {
        let omega = (-(10000f64.ln()) * i as f64 / half as f64).exp() as f32;
        let angle = t as f32 * omega;
        row[2 * i] = angle.sin();
        row[2 * i + 1] = angle.cos();
    }
    row
}

/// Position embeddings, pooling and projection from DaViT features to image tokens.
#[derive(Clone, Debug)]
pub struct ImageProjector {
    /// `image_pos_embed.row_embeddings.weight`, `(max_pos, C/2)`.
    row_embeddings: Tensor,
    /// `image_pos_embed.column_embeddings.weight`, `(max_pos, C - C/2)`.
    column_embeddings: Tensor,
    /// `(C,)`: the single-frame temporal embedding (a fixed table, not learned).
    temporal: Tensor,
    /// `image_projection`, `(C, D)` (the original checkpoints store it input-major).
    projection: Tensor,
    norm: LayerNorm,
}

impl ImageProjector {
    /// Reads the projector's weights from the checkpoint root `vb`.
    pub fn new(cfg: &Florence2Config, vb: VarBuilder) -> Result<Self> {
        let c = *cfg.vision.dim_embed.last().expect("DaViT has stages");
        let d = cfg.vision.projection_dim;
        let n = cfg.vision.max_pos_embeddings;
        let pos = vb.pp("image_pos_embed");
        let normal = Init::Randn {
            mean: 0.0,
            stdev: 1.0,
        };
        let row_embeddings =
            pos.pp("row_embeddings")
                .get_with_hints((n, c / 2), "weight", normal)?;
        let column_embeddings =
            pos.pp("column_embeddings")
                .get_with_hints((n, c - c / 2), "weight", normal)?;
        let projection = vb.get_with_hints(
            (c, d),
            "image_projection",
            Init::Randn {
                mean: 0.0,
                stdev: (c as f64).powf(-0.5),
            },
        )?;
        let temporal =
            Tensor::new(temporal_embedding_row(0, c), vb.device())?.to_dtype(vb.dtype())?;
        Ok(Self {
            row_embeddings,
            column_embeddings,
            temporal,
            projection,
            norm: layer_norm(d, cfg.layer_norm_eps, vb.pp("image_proj_norm"))?,
        })
    }

    /// `(B, G, G, C)` DaViT features → `(B, 1 + G², D)` image tokens.
    pub fn forward(&self, features: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = features.dims4()?;
        let max = self.row_embeddings.dim(0)?;
        if h > max || w > max {
            candle_core::bail!("{h}×{w} patch grid exceeds the {max} learned image positions");
        }
        let cols = self.column_embeddings.narrow(0, 0, w)?; // (W, C - C/2)
        let rows = self.row_embeddings.narrow(0, 0, h)?; // (H, C/2)
        let pos = Tensor::cat(
            &[
                cols.unsqueeze(0)?.broadcast_as((h, w, cols.dim(1)?))?,
                rows.unsqueeze(1)?.broadcast_as((h, w, rows.dim(1)?))?,
            ],
            D::Minus1,
        )?;
        let x = features
            .broadcast_add(&pos)?
            .broadcast_add(&self.temporal)?
            .reshape((b, h * w, c))?;
        let pooled = x.mean_keepdim(1)?;
        let tokens = Tensor::cat(&[pooled, x], 1)?;
        let projected = tokens.broadcast_matmul(&self.projection)?;
        self.norm.forward(&projected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_temporal_row_alternates_zero_and_one() {
        let row = temporal_embedding_row(0, 6);
        assert_eq!(row, vec![0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        let row = temporal_embedding_row(1, 4);
        assert!((row[0] - 1f32.sin()).abs() < 1e-7);
        assert!((row[2] - 0.01f32.sin()).abs() < 1e-7);
    }
}
