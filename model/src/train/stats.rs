//! Normalisation statistics from the training split, written into the model configuration
//! (and so into the checkpoint's `config.json`): per-axis mean/std of the trajectory
//! increments and the action translation bounds of the preset's action mode.

use nalgebra::Vector3;

use super::Sample;
use crate::action::ActionNormalizer;
use crate::config::GeomVlaConfig;
use crate::trajectory::DisplacementStats;

/// The smallest per-axis standard deviation kept (metres per step): a split in which an axis
/// never moves must not divide by zero.
pub const MIN_DISPLACEMENT_STD: f32 = 1e-4;

/// Mean and standard deviation per axis of every valid track increment, `None` when no
/// sample has a valid one.
pub fn displacement_stats(samples: &[Sample]) -> Option<DisplacementStats> {
    let mut n = 0f64;
    let mut sum = [0f64; 3];
    let mut sq = [0f64; 3];
    for t in samples.iter().filter_map(|s| s.tracks.as_ref()) {
        for (d, &m) in t.increments.iter().zip(&t.mask) {
            if m > 0.0 {
                n += 1.0;
                for k in 0..3 {
                    sum[k] += d[k] as f64;
                    sq[k] += (d[k] as f64).powi(2);
                }
            }
        }
    }
    if n == 0.0 {
        return None;
    }
    let mean = sum.map(|s| s / n);
    let std = std::array::from_fn(|k| {
        ((sq[k] / n - mean[k] * mean[k]).max(0.0).sqrt() as f32).max(MIN_DISPLACEMENT_STD)
    });
    Some(DisplacementStats {
        mean: mean.map(|m| m as f32),
        std,
    })
}

/// Translation bounds (in the configuration's action mode, widened by the normaliser's
/// margin) of every demonstrated chunk, `None` for an empty split.
pub fn action_bounds(cfg: &GeomVlaConfig, samples: &[Sample]) -> Option<ActionNormalizer> {
    let codec = cfg.action.codec();
    let mut translations: Vec<Vector3<f64>> = Vec::new();
    for s in samples {
        for (arm, poses) in s.action.poses.iter().enumerate() {
            let Some(p) = s.observation.proprio.get(arm) else {
                continue;
            };
            translations.extend(
                codec
                    .to_mode(&p.ee_pose_base, poses)
                    .iter()
                    .map(|d| d.translation.vector),
            );
        }
    }
    ActionNormalizer::from_translations(&translations)
}

/// Which statistics a stage sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StatsUpdate {
    /// Both (a run that starts the trajectory denoiser).
    All,
    /// Action bounds only (the trajectory denoiser keeps the statistics it was trained with).
    ActionOnly,
}

/// Writes the statistics of `samples` into `cfg`. Returns what changed, for the log.
pub fn apply_stats(cfg: &mut GeomVlaConfig, samples: &[Sample], which: StatsUpdate) -> String {
    let mut said = Vec::new();
    if which == StatsUpdate::All
        && let Some(d) = displacement_stats(samples)
    {
        said.push(format!(
            "track increments mean {:?} m, std {:?} m",
            d.mean, d.std
        ));
        cfg.trajectory.displacement = d;
    }
    if let Some(b) = action_bounds(cfg, samples) {
        said.push(format!(
            "action translation bounds lo {:?} hi {:?} m ({:?} mode)",
            b.lo.map(|v| (v * 1e4).round() / 1e4),
            b.hi.map(|v| (v * 1e4).round() / 1e4),
            cfg.action.mode
        ));
        cfg.action.normalizer = b;
    }
    said.join("; ")
}
