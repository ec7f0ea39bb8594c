//! The frozen trajectory denoiser's part of the motion stage for observations seen again and
//! again (stage-two training samples, epoch after epoch), when stage two keeps stage one's
//! trajectory denoiser fixed ([`super::GeomVla::with_frozen_trajectory`]). With the VLM frozen
//! too, the denoiser's output is a fixed function of the front view and the instruction (its
//! noise is seeded by their content), so a step need not run it again: what is left is the
//! motion fusion and the action denoiser.

use super::content_cache::ContentCache;
use super::pixel_cache::content_hash;
use crate::observation::{CameraView, Observation};

/// `(width, height, RGB hash, depth hash, calibration hash, instruction hash)`.
pub(super) type Key = (u32, u32, u64, u64, u64, u64);

/// The content key of `front` and the instruction of `obs`: everything the trajectory stage
/// reads (the image, the depth the anchors are lifted with, intrinsics and extrinsics).
pub(super) fn key(obs: &Observation, front: &CameraView) -> Key {
    let depth: Vec<u8> = front.depth_m.iter().flat_map(|d| d.to_le_bytes()).collect();
    let p = &front.t_base_cam;
    let calibration: Vec<u8> = [front.fx, front.fy, front.cx, front.cy]
        .into_iter()
        .chain(p.translation.vector.iter().copied())
        .chain(p.rotation.coords.iter().copied())
        .flat_map(|v| v.to_le_bytes())
        .collect();
    (
        front.width,
        front.height,
        content_hash(&front.rgb),
        content_hash(&depth),
        content_hash(&calibration),
        content_hash(obs.instruction.as_bytes()),
    )
}

/// A [`Key`] folded into one seed (the frozen stage's noise).
pub(super) fn seed(key: &Key) -> u64 {
    let bytes: Vec<u8> = [key.0 as u64, key.1 as u64, key.2, key.3, key.4, key.5]
        .into_iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    content_hash(&bytes)
}

/// Frozen trajectory stages (`S`: the policy's `TrajectoryStage`) by observation content.
#[derive(Debug)]
pub(super) struct TrajectoryCache<S> {
    stages: ContentCache<Key, Option<S>>,
}

impl<S> Default for TrajectoryCache<S> {
    fn default() -> Self {
        Self {
            stages: ContentCache::default(),
        }
    }
}

impl<S: Clone> TrajectoryCache<S> {
    /// The stage of `key`, computed by `compute` on first sight only (`None`: no anchor had
    /// valid depth).
    pub(super) fn get_or_compute<E>(
        &self,
        key: Key,
        compute: impl FnOnce() -> Result<Option<S>, E>,
    ) -> Result<Option<S>, E> {
        self.stages.get_or_compute(key, compute)
    }

    /// Observations held.
    pub(super) fn len(&self) -> usize {
        self.stages.len()
    }
}
