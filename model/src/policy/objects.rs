//! The privileged-state diagnostic's object tokens
//! ([`crate::config::GeomVlaConfig::privileged_objects`]): one token per task object, at the
//! object's exact base-frame centre (its position for the action denoiser's 3D RoPE),
//! carrying a one-hot of its slot and its heading about the vertical as `(cos 4ψ, sin 4ψ)` (a
//! square block looks the same after a quarter turn). They are appended to the scene tokens
//! the action denoiser (and the joint-angle denoiser) attends to; the scene tokens themselves,
//! the trajectory stage and what is drawn are unchanged.

use candle_core::{Device, Module, Tensor};
use candle_nn::VarBuilder;
use nalgebra::Isometry3;

use super::PolicyError;
use crate::error::ModelError;
use crate::layers::{Linear, linear};

/// Channels of one object's description: its slot one-hot, then `cos 4ψ`, `sin 4ψ`.
fn features_of(slots: usize, slot: usize, pose: &Isometry3<f64>) -> Vec<f32> {
    let x = pose.rotation * nalgebra::Vector3::x();
    let psi = x.y.atan2(x.x);
    let mut f = vec![0f32; slots + 2];
    f[slot] = 1.0;
    f[slots] = (4.0 * psi).cos() as f32;
    f[slots + 1] = (4.0 * psi).sin() as f32;
    f
}

/// The object tokens of one observation, ready to append to the scene tokens.
#[derive(Clone, Debug)]
pub(super) struct ObjectInputs {
    /// `(1, slots, D_vlm)`.
    pub(super) tokens: Tensor,
    /// `(1, slots, 3)`, metres, base frame.
    pub(super) positions: Tensor,
    /// `(1, slots)`: 1 for a slot with an object, 0 past the observation's objects.
    pub(super) valid: Tensor,
}

/// The projection of an object's description to a scene-token-wide token (`objects.proj`).
#[derive(Clone, Debug)]
pub(super) struct ObjectTokens {
    slots: usize,
    proj: Linear,
}

impl ObjectTokens {
    /// `slots` object slots, tokens `width` wide, weights under `vb` (`proj`).
    pub(super) fn new(slots: usize, width: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            slots,
            proj: linear(slots + 2, width, vb.pp("proj"))?,
        })
    }

    /// The tokens of `objects` (the task's order); objects past the last slot are not seen.
    /// An observation without objects is an error: this diagnostic needs the simulator's
    /// state.
    pub(super) fn inputs(
        &self,
        objects: &[Isometry3<f64>],
        device: &Device,
    ) -> Result<ObjectInputs, PolicyError> {
        if objects.is_empty() {
            return Err(PolicyError::Observation(ModelError::InvalidObservation(
                format!(
                    "this policy reads the task objects' poses ({} privileged object slot(s), a \
                 simulator-only diagnostic); the observation has none",
                    self.slots
                ),
            )));
        }
        let k = self.slots;
        let mut feats = Vec::with_capacity(k * (k + 2));
        let mut positions = Vec::with_capacity(3 * k);
        let mut valid = Vec::with_capacity(k);
        for slot in 0..k {
            match objects.get(slot) {
                Some(p) => {
                    feats.extend(features_of(k, slot, p));
                    let t = p.translation.vector;
                    positions.extend([t.x as f32, t.y as f32, t.z as f32]);
                    valid.push(1f32);
                }
                None => {
                    feats.extend(vec![0f32; k + 2]);
                    positions.extend([0f32; 3]);
                    valid.push(0f32);
                }
            }
        }
        let feats = Tensor::from_vec(feats, (1, k, k + 2), device)?;
        Ok(ObjectInputs {
            tokens: self.proj.forward(&feats)?,
            positions: Tensor::from_vec(positions, (1, k, 3), device)?,
            valid: Tensor::from_vec(valid, (1, k), device)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn a_quarter_turn_leaves_a_blocks_description_unchanged_and_an_eighth_flips_it() {
        let at = |yaw: f64| {
            Isometry3::new(nalgebra::Vector3::new(0.3, 0.1, 0.02), {
                nalgebra::Vector3::z() * yaw
            })
        };
        let a = features_of(3, 1, &at(0.2));
        let b = features_of(3, 1, &at(0.2 + FRAC_PI_2));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-6, "{a:?} vs {b:?}");
        }
        let c = features_of(3, 1, &at(0.2 + FRAC_PI_2 / 2.0));
        assert!((a[3] + c[3]).abs() < 1e-6 && (a[4] + c[4]).abs() < 1e-6);
        assert_eq!(&a[..3], &[0.0, 1.0, 0.0]);
    }
}
