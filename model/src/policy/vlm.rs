//! Florence-2 over an observation: the views' patch tokens, the front view's pooled token and
//! the language tokens, through the feature, stem and pixel caches when the model has them.

use candle_core::Tensor;

use super::{GeomVla, PolicyError};
use crate::florence2::preprocess_image;
use crate::observation::{CameraView, Observation};

/// What Florence-2 gives one observation.
#[derive(Clone, Debug)]
pub(super) struct VlmFeatures {
    /// Patch tokens `(V', P, D)` of the encoded views, the front view first.
    pub(super) patches: Tensor,
    /// The front view's pooled token `(1, 1, D)`.
    pub(super) pooled_front: Tensor,
    /// Language tokens `(1, L, D)`.
    pub(super) language: Tensor,
    /// `L`.
    pub(super) text_tokens: usize,
}

impl GeomVla {
    /// Florence-2 over the views `views` of `obs` (the front view, index 0, first: the
    /// language and pooled tokens are read from its encoding) with the instruction: patch
    /// tokens `(V', P, D)`, the front view's pooled token `(1, 1, D)` and the language tokens
    /// `(1, L, D)`. Views are encoded independently, so leaving one out changes no other's
    /// tokens.
    pub(super) fn encode_vlm(
        &self,
        obs: &Observation,
        views: &[usize],
    ) -> Result<VlmFeatures, PolicyError> {
        match (&self.feature_cache, self.frozen_vlm) {
            (Some(cache), true) => cache.get_or_encode(obs, views, || self.run_vlm(obs, views)),
            _ => self.run_vlm(obs, views),
        }
    }

    /// [`GeomVla::encode_vlm`] without the feature cache.
    fn run_vlm(&self, obs: &Observation, views: &[usize]) -> Result<VlmFeatures, PolicyError> {
        let dev = &self.device;
        let fcfg = self.florence.config();
        let (s, grid, d) = (fcfg.image_size(), fcfg.patch_grid(), fcfg.hidden_size());
        if views.first() != Some(&0) {
            return Err(PolicyError::Candle(candle_core::Error::Msg(format!(
                "encode_vlm: views {views:?} must start with the front view 0"
            ))));
        }
        let pixels = |v: &CameraView| match &self.pixel_cache {
            Some(cache) => cache.pixels(v, s, dev),
            None => preprocess_image(&v.rgb, v.width, v.height, s, dev),
        };
        let image = match (&self.stem_cache, self.frozen_vlm) {
            (Some(cache), false) => {
                let k = self.frozen_vision_stages;
                let stems = views
                    .iter()
                    .map(|&i| {
                        let v = &obs.views[i];
                        cache.get_or_compute(v, || {
                            self.florence.vision_stem(&pixels(v)?.unsqueeze(0)?, k)
                        })
                    })
                    .collect::<candle_core::Result<Vec<_>>>()?;
                self.florence
                    .encode_image_from(&Tensor::cat(&stems, 0)?, k)?
            }
            _ => {
                let pixels = views
                    .iter()
                    .map(|&i| pixels(&obs.views[i]))
                    .collect::<candle_core::Result<Vec<_>>>()?;
                self.florence.encode_image(&Tensor::stack(&pixels, 0)?)?
            }
        };
        let views = views.len();
        let n_img = image.dim(1)?;
        let max_text = fcfg.text.max_position_embeddings.saturating_sub(n_img);
        let ids = self
            .tokenizer
            .encode(&obs.instruction, max_text)
            .map_err(PolicyError::Tokenizer)?;
        let l = ids.len();
        let ids = Tensor::new(ids.as_slice(), dev)?.unsqueeze(0)?;
        let text = self
            .florence
            .embed_text(&ids)?
            .broadcast_as((views, l, d))?
            .contiguous()?;
        let encoded = self.florence.encode(&image, &text)?;
        let encoded = if self.frozen_vlm {
            encoded.detach()
        } else {
            encoded
        };
        Ok(VlmFeatures {
            language: encoded.narrow(0, 0, 1)?.narrow(1, n_img, l)?.contiguous()?,
            pooled_front: encoded.narrow(0, 0, 1)?.narrow(1, 0, 1)?,
            patches: encoded.narrow(1, 1, grid * grid)?,
            text_tokens: l,
        })
    }
}
