//! Action modes (absolute poses, deltas to the current pose, chained deltas) and the per-axis
//! translation normalisation to `[-1, 1]`.
//!
//! All poses are end-effector poses in the arm's base frame (`T_base_ee`). Deltas are taken in
//! the base frame: `Δt = t_k - t_ref`, `ΔR = R_k · R_refᵀ`, so that `t_k = t_ref + Δt`,
//! `R_k = ΔR · R_ref`, where the reference is the current pose (current-relative) or the
//! previous pose of the chunk (chained, starting from the current pose).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::rotation::RotationFormat;

/// Margin added on each side of the training-set translation bounds, metres.
pub const BOUNDS_MARGIN_M: f64 = 0.04;

/// What the translation/rotation part of an action means.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionMode {
    /// Absolute end-effector poses in the base frame.
    Absolute,
    /// Every step relative to the current (observed) pose.
    CurrentRelative,
    /// Every step relative to the previous step; the first to the current pose.
    Chained,
}

/// Per-axis affine map of translations (in the action mode's space, metres) to `[-1, 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionNormalizer {
    /// Lower bound per axis (already widened), metres.
    pub lo: [f64; 3],
    /// Upper bound per axis (already widened), metres.
    pub hi: [f64; 3],
}

impl ActionNormalizer {
    /// From explicit (already widened) bounds.
    pub fn new(lo: [f64; 3], hi: [f64; 3]) -> Self {
        Self { lo, hi }
    }

    /// From training-set translations: per-axis min/max widened by [`BOUNDS_MARGIN_M`].
    /// Returns `None` for an empty set.
    pub fn from_translations(samples: &[Vector3<f64>]) -> Option<Self> {
        let first = samples.first()?;
        let (mut lo, mut hi) = (*first, *first);
        for s in samples {
            lo = lo.inf(s);
            hi = hi.sup(s);
        }
        let m = BOUNDS_MARGIN_M;
        Some(Self {
            lo: [lo.x - m, lo.y - m, lo.z - m],
            hi: [hi.x + m, hi.y + m, hi.z + m],
        })
    }

    /// Metres → `[-1, 1]` (values outside the bounds map outside the interval).
    pub fn normalise(&self, t: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| 2.0 * (t[i] - self.lo[i]) / (self.hi[i] - self.lo[i]) - 1.0)
    }

    /// `[-1, 1]` → metres.
    pub fn denormalise(&self, n: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| self.lo[i] + (n[i] + 1.0) * 0.5 * (self.hi[i] - self.lo[i]))
    }

    /// Per-axis `(scale, offset)` with `metres = n·scale + offset`.
    pub fn denormalise_affine(&self) -> ([f64; 3], [f64; 3]) {
        let scale = std::array::from_fn(|i| 0.5 * (self.hi[i] - self.lo[i]));
        let offset = std::array::from_fn(|i| 0.5 * (self.hi[i] + self.lo[i]));
        (scale, offset)
    }

    /// Error text if any axis is empty or inverted.
    pub fn validate(&self) -> Result<(), String> {
        for i in 0..3 {
            if self.hi[i] - self.lo[i] <= 1e-9 || !self.hi[i].is_finite() || !self.lo[i].is_finite()
            {
                return Err(format!(
                    "translation bounds axis {i}: hi {} must exceed lo {}",
                    self.hi[i], self.lo[i]
                ));
            }
        }
        Ok(())
    }
}

/// Converts chunks of end-effector poses to action vectors and back.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionCodec {
    /// Meaning of the translation/rotation channels.
    pub mode: ActionMode,
    /// Rotation channels' format.
    pub rotation: RotationFormat,
    /// Translation normalisation.
    pub normalizer: ActionNormalizer,
}

impl ActionCodec {
    /// Channels of one action: 3 translation + rotation.
    pub fn dim(&self) -> usize {
        3 + self.rotation.dim()
    }

    /// Poses relative to the mode's references (identity mode: unchanged).
    pub fn to_mode(
        &self,
        current: &Isometry3<f64>,
        poses: &[Isometry3<f64>],
    ) -> Vec<Isometry3<f64>> {
        let mut reference = *current;
        poses
            .iter()
            .map(|p| {
                let out = match self.mode {
                    ActionMode::Absolute => *p,
                    ActionMode::CurrentRelative | ActionMode::Chained => delta(&reference, p),
                };
                if self.mode == ActionMode::Chained {
                    reference = *p;
                }
                out
            })
            .collect()
    }

    /// Inverse of [`ActionCodec::to_mode`].
    pub fn from_mode(
        &self,
        current: &Isometry3<f64>,
        deltas: &[Isometry3<f64>],
    ) -> Vec<Isometry3<f64>> {
        let mut reference = *current;
        deltas
            .iter()
            .map(|d| {
                let out = match self.mode {
                    ActionMode::Absolute => *d,
                    ActionMode::CurrentRelative | ActionMode::Chained => apply_delta(&reference, d),
                };
                if self.mode == ActionMode::Chained {
                    reference = out;
                }
                out
            })
            .collect()
    }

    /// Poses → flat action vectors `[normalised translation (3), rotation (r)]` per step.
    pub fn encode(&self, current: &Isometry3<f64>, poses: &[Isometry3<f64>]) -> Vec<Vec<f64>> {
        self.to_mode(current, poses)
            .iter()
            .map(|d| {
                let mut v = self
                    .normalizer
                    .normalise(&d.translation.vector)
                    .as_slice()
                    .to_vec();
                v.extend(self.rotation.encode(&d.rotation.to_rotation_matrix()));
                v
            })
            .collect()
    }

    /// Flat action vectors → poses in the base frame.
    pub fn decode(&self, current: &Isometry3<f64>, actions: &[Vec<f64>]) -> Vec<Isometry3<f64>> {
        let deltas: Vec<Isometry3<f64>> = actions
            .iter()
            .map(|a| {
                let t = self.normalizer.denormalise(&Vector3::new(a[0], a[1], a[2]));
                let r = self.rotation.decode(&a[3..3 + self.rotation.dim()]);
                Isometry3::from_parts(
                    Translation3::from(t),
                    UnitQuaternion::from_rotation_matrix(&r),
                )
            })
            .collect();
        self.from_mode(current, &deltas)
    }
}

/// Base-frame delta from `reference` to `pose`.
fn delta(reference: &Isometry3<f64>, pose: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector - reference.translation.vector),
        pose.rotation * reference.rotation.inverse(),
    )
}

/// Applies a base-frame delta to `reference`.
fn apply_delta(reference: &Isometry3<f64>, d: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(reference.translation.vector + d.translation.vector),
        d.rotation * reference.rotation,
    )
}
