//! Florence-2's outputs for observations a frozen VLM sees again and again (training samples,
//! epoch after epoch). With the VLM frozen its tokens are a fixed function of the images and
//! the instruction, so a training step need not run the vision tower and the encoder again:
//! what is left is the denoisers.

use super::VlmFeatures;
use super::content_cache::ContentCache;
use super::pixel_cache::content_hash;
use crate::observation::Observation;

/// The encoded views' indices and image sizes with a hash of their bytes, and of the
/// instruction.
type Key = (Vec<(usize, u32, u32, u64)>, u64);

/// Frozen-VLM features by observation content.
#[derive(Debug, Default)]
pub struct FeatureCache {
    features: ContentCache<Key, VlmFeatures>,
}

/// The key of encoding `views` of `obs`.
fn key(obs: &Observation, views: &[usize]) -> Key {
    let images = views
        .iter()
        .map(|&i| {
            let v = &obs.views[i];
            (i, v.width, v.height, content_hash(&v.rgb))
        })
        .collect();
    (images, content_hash(obs.instruction.as_bytes()))
}

impl FeatureCache {
    /// The features of `views` of `obs`, computed by `encode` on first sight only.
    pub(super) fn get_or_encode<E>(
        &self,
        obs: &Observation,
        views: &[usize],
        encode: impl FnOnce() -> Result<VlmFeatures, E>,
    ) -> Result<VlmFeatures, E> {
        self.features.get_or_compute(key(obs, views), encode)
    }

    /// Observations held.
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
