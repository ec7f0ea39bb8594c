//! Florence-2 input pixels of camera images the policy sees again and again (training samples,
//! epoch after epoch): the bicubic resize, about a tenth of a training step, runs once per
//! image. Images are keyed by their size and a 64-bit hash of their bytes.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use candle_core::{Device, Result, Tensor};

use crate::florence2::{pixels_from_resized, resize_bicubic_rgb8};
use crate::observation::CameraView;

/// `(width, height, target size, byte hash)`.
type Key = (u32, u32, usize, u64);

/// Resized RGB images by content.
#[derive(Debug, Default)]
pub struct PixelCache {
    resized: Mutex<HashMap<Key, Arc<Vec<u8>>>>,
}

/// FNV-style hash over 8-byte words (fast enough to be negligible beside the resize).
pub(super) fn content_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ bytes.len() as u64;
    let words = bytes.chunks_exact(8);
    let tail = words.remainder();
    for w in words {
        let v = u64::from_le_bytes(w.try_into().expect("8-byte chunk"));
        h = (h ^ v).wrapping_mul(0x0000_0100_0000_01b3).rotate_left(29);
    }
    for &b in tail {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl PixelCache {
    /// The Florence-2 pixels `(3, size, size)` of `view`, resizing only on first sight.
    pub fn pixels(&self, view: &CameraView, size: usize, device: &Device) -> Result<Tensor> {
        let key = (view.width, view.height, size, content_hash(&view.rgb));
        let cached = self
            .resized
            .lock()
            .expect("pixel cache lock")
            .get(&key)
            .cloned();
        let resized = match cached {
            Some(r) => r,
            None => {
                let r = Arc::new(resize_bicubic_rgb8(
                    &view.rgb,
                    view.width,
                    view.height,
                    size,
                    size,
                )?);
                self.resized
                    .lock()
                    .expect("pixel cache lock")
                    .insert(key, r.clone());
                r
            }
        };
        pixels_from_resized(&resized, size, device)
    }

    /// Images held.
    pub fn len(&self) -> usize {
        self.resized.lock().expect("pixel cache lock").len()
    }

    /// Whether no image is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::florence2::preprocess_image;
    use nalgebra::Isometry3;

    fn view(seed: u8) -> CameraView {
        let (w, h) = (40u32, 30u32);
        CameraView {
            name: "front".into(),
            width: w,
            height: h,
            rgb: (0..w * h * 3)
                .map(|i| (i as u8).wrapping_mul(seed))
                .collect(),
            depth_m: vec![1.0; (w * h) as usize],
            fx: 30.0,
            fy: 30.0,
            cx: 20.0,
            cy: 15.0,
            t_base_cam: Isometry3::identity(),
        }
    }

    /// Cached pixels equal the uncached preprocessing exactly, the second look is a hit, and
    /// an image differing in one byte is not confused with it.
    #[test]
    fn cached_pixels_equal_preprocessing_and_tell_images_apart() -> Result<()> {
        let dev = Device::Cpu;
        let cache = PixelCache::default();
        let a = view(7);
        let mut b = a.clone();
        b.rgb[1000] ^= 1;
        for v in [&a, &a, &b] {
            let got = cache.pixels(v, 16, &dev)?.flatten_all()?.to_vec1::<f32>()?;
            let want = preprocess_image(&v.rgb, v.width, v.height, 16, &dev)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            assert_eq!(got, want);
        }
        assert_eq!(cache.len(), 2);
        Ok(())
    }
}
