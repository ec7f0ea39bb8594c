//! What each step sees: the split by episode, the epoch-wise batch order, each slot's flow
//! seed and the proprioception noise of stage two, all functions of the seed.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::sample::Sample;
use crate::observation::Observation;

/// The sample indices of optimiser step `step` (0-based): slot `j` of the step is sample
/// `perm_e[g mod n]` with `g = step·per_step + j`, `e = g / n` and `perm_e` the permutation
/// of epoch `e` drawn from `ChaCha8Rng(seed, e)`.
pub fn batch_indices(seed: u64, step: usize, per_step: usize, n: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(per_step);
    let mut cached: Option<(usize, Vec<usize>)> = None;
    for j in 0..per_step {
        let g = step * per_step + j;
        let epoch = g / n;
        if cached.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let mut perm: Vec<usize> = (0..n).collect();
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ (epoch as u64).wrapping_mul(0x9e37_79b9));
            perm.shuffle(&mut rng);
            cached = Some((epoch, perm));
        }
        let (_, perm) = cached.as_ref().expect("permutation just built");
        out.push(perm[g % n]);
    }
    out
}

/// Splits episodes (by `origin.episode`, sorted) deterministically: every `k`-th episode
/// (`k = round(1 / held_out)`, starting from a seeded offset) is held out. Returns
/// `(train, held_out)`; with `held_out = 0` everything trains.
pub fn split_by_episode(
    samples: Vec<Sample>,
    held_out: f64,
    seed: u64,
) -> (Vec<Sample>, Vec<Sample>) {
    let mut episodes: Vec<String> = samples.iter().map(|s| s.origin.episode.clone()).collect();
    episodes.sort();
    episodes.dedup();
    if held_out <= 0.0 || episodes.len() < 2 {
        return (samples, Vec::new());
    }
    let k = ((1.0 / held_out).round() as usize).clamp(2, episodes.len());
    let offset = (seed as usize) % k;
    let test: Vec<&String> = episodes
        .iter()
        .enumerate()
        .filter(|(i, _)| i % k == offset)
        .map(|(_, e)| e)
        .collect();
    samples
        .into_iter()
        .partition(|s| !test.contains(&&s.origin.episode))
}

/// `obs` with Gaussian noise of `sigma_m` metres per axis on every arm's end-effector
/// position, drawn from `ChaCha8Rng(seed)` (a stream apart from the flow's).
pub(super) fn proprio_noise(obs: &Observation, sigma_m: f64, seed: u64) -> Observation {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5052_4f50_5249_4f00);
    let mut out = obs.clone();
    for arm in &mut out.proprio {
        let t = &mut arm.ee_pose_base.translation.vector;
        for i in 0..3 {
            t[i] += sigma_m * rng.sample::<f64, _>(StandardNormal);
        }
    }
    out
}

/// The flow seed of slot `j` of step `step`.
pub(super) fn sample_seed(seed: u64, step: usize, j: usize) -> u64 {
    seed.wrapping_mul(0x2545_f491_4f6c_dd1d)
        ^ ((step as u64) << 20)
        ^ (j as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::ArmProprio;
    use nalgebra::{Isometry3, Vector3};

    #[test]
    fn proprio_noise_moves_only_the_positions_by_sigma_and_depends_on_the_seed() {
        let pose = Isometry3::new(Vector3::new(0.3, -0.1, 0.2), Vector3::new(0.1, 0.2, 0.3));
        let obs = Observation {
            views: Vec::new(),
            proprio: vec![ArmProprio {
                ee_pose_base: pose,
                gripper_open: 0.7,
            }],
            instruction: "stack".into(),
            objects: Vec::new(),
        };
        let sigma = 0.01;
        let n = 4000;
        let mut sum = Vector3::zeros();
        let mut sq = Vector3::zeros();
        for seed in 0..n {
            let noisy = proprio_noise(&obs, sigma, seed);
            let p = &noisy.proprio[0];
            assert_eq!(p.ee_pose_base.rotation, pose.rotation);
            assert_eq!(p.gripper_open, 0.7);
            assert_eq!(noisy.instruction, "stack");
            let d = p.ee_pose_base.translation.vector - pose.translation.vector;
            sum += d;
            sq += d.component_mul(&d);
        }
        let mean = sum / n as f64;
        let std = (sq / n as f64 - mean.component_mul(&mean)).map(f64::sqrt);
        for i in 0..3 {
            assert!(mean[i].abs() < 0.001, "axis {i} mean {}", mean[i]);
            assert!(
                (std[i] / sigma - 1.0).abs() < 0.05,
                "axis {i} std {}",
                std[i]
            );
        }
        let a = proprio_noise(&obs, sigma, 7).proprio[0].ee_pose_base;
        let b = proprio_noise(&obs, sigma, 7).proprio[0].ee_pose_base;
        let c = proprio_noise(&obs, sigma, 8).proprio[0].ee_pose_base;
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn batches_cover_every_sample_once_per_epoch_and_depend_only_on_the_seed() {
        let n = 10;
        let all: Vec<usize> = (0..5).flat_map(|s| batch_indices(3, s, 4, n)).collect();
        let mut first: Vec<usize> = all[..n].to_vec();
        first.sort();
        assert_eq!(first, (0..n).collect::<Vec<_>>());
        let mut second: Vec<usize> = all[n..2 * n].to_vec();
        second.sort();
        assert_eq!(second, (0..n).collect::<Vec<_>>());
        assert_ne!(all[..n], all[n..2 * n], "each epoch has its own order");
        assert_eq!(batch_indices(3, 4, 4, n), batch_indices(3, 4, 4, n));
        assert_ne!(batch_indices(3, 0, 4, n), batch_indices(4, 0, 4, n));
    }
}
