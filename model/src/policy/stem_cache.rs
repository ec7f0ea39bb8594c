//! The frozen first DaViT stages' output of camera images the policy sees again and again
//! (training samples, epoch after epoch), when only Florence-2's later stages, projector and
//! encoder train ([`super::GeomVla::with_frozen_vision_stages`]): the high-resolution stages,
//! most of the vision tower's cost, then run once per image. Images are keyed by their size
//! and a 64-bit hash of their bytes.

use candle_core::{Result, Tensor};

use super::content_cache::ContentCache;
use super::pixel_cache::content_hash;
use crate::observation::CameraView;

/// `(width, height, byte hash)`.
type Key = (u32, u32, u64);

/// Detached stage outputs `(1, H, W, C)` by image content.
#[derive(Debug, Default)]
pub struct StemCache {
    stems: ContentCache<Key, Tensor>,
}

impl StemCache {
    /// The stem of `view`, computed by `compute` (then detached) on first sight only.
    pub fn get_or_compute(
        &self,
        view: &CameraView,
        compute: impl FnOnce() -> Result<Tensor>,
    ) -> Result<Tensor> {
        let key = (view.width, view.height, content_hash(&view.rgb));
        self.stems.get_or_compute(key, || Ok(compute()?.detach()))
    }

    /// Images held.
    pub fn len(&self) -> usize {
        self.stems.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
