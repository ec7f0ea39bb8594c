//! The frozen first DaViT stages' output of camera images the policy sees again and again
//! (training samples, epoch after epoch), when only Florence-2's later stages, projector and
//! encoder train ([`super::GeomVla::with_frozen_vision_stages`]): the high-resolution stages,
//! most of the vision tower's cost, then run once per image. Images are keyed by their size
//! and a 64-bit hash of their bytes.

use std::collections::HashMap;
use std::sync::Mutex;

use candle_core::{Result, Tensor};

use super::pixel_cache::content_hash;
use crate::observation::CameraView;

/// `(width, height, byte hash)`.
type Key = (u32, u32, u64);

/// Detached stage outputs `(1, H, W, C)` by image content.
#[derive(Debug, Default)]
pub struct StemCache {
    stems: Mutex<HashMap<Key, Tensor>>,
}

impl StemCache {
    /// The stem of `view`, computed by `compute` (then detached) on first sight only.
    pub fn get_or_compute(
        &self,
        view: &CameraView,
        compute: impl FnOnce() -> Result<Tensor>,
    ) -> Result<Tensor> {
        let key = (view.width, view.height, content_hash(&view.rgb));
        if let Some(hit) = self.lock().get(&key) {
            return Ok(hit.clone());
        }
        let stem = compute()?.detach();
        self.lock().insert(key, stem.clone());
        Ok(stem)
    }

    /// Images held.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Key, Tensor>> {
        // A panic while holding the lock leaves the map as it was: use it.
        self.stems
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}
