//! A seeded disturbance of the follower's commands while a scripted expert demonstrates
//! (DART, Laskey et al. 2017): the follower is pushed off the expert's path by a smooth random
//! offset on its arm joints, and the expert's own targets (the recorded leader) keep steering
//! to the task. Trained on the leader's targets, a policy sees states off the demonstrated
//! path together with the command that leads back to it. The offset acts during the expert's
//! transits and fades out quickly ([`SETTLE_S`]) when a precise move near an object begins,
//! so grasps and placements still succeed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::station::arm::ARM_JOINTS;

/// Time constant (s) with which the offset fades while the disturbance is inactive.
pub const SETTLE_S: f64 = 0.08;

/// An Ornstein–Uhlenbeck offset per arm joint: stationary standard deviation `sigma_rad`,
/// correlation time `correlation_s`, starting at zero every episode.
#[derive(Clone, Debug)]
pub struct Disturbance {
    sigma_rad: f64,
    correlation_s: f64,
    seed: u64,
    episodes: u64,
    rng: ChaCha8Rng,
    offset: [f64; ARM_JOINTS],
}

impl Disturbance {
    /// A disturbance of `sigma_rad` (finite, ≥ 0) per joint whose offsets decorrelate over
    /// `correlation_s` (finite, > 0); episode `k` draws from `seed + k`. Out-of-range values
    /// are an error message.
    pub fn new(sigma_rad: f64, correlation_s: f64, seed: u64) -> Result<Self, String> {
        if !(sigma_rad.is_finite() && sigma_rad >= 0.0) {
            return Err(format!(
                "disturbance: sigma must be a non-negative number of radians, got {sigma_rad}"
            ));
        }
        if !(correlation_s.is_finite() && correlation_s > 0.0) {
            return Err(format!(
                "disturbance: the correlation time must be a positive number of seconds, got \
                 {correlation_s}"
            ));
        }
        Ok(Self {
            sigma_rad,
            correlation_s,
            seed,
            episodes: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            offset: [0.0; ARM_JOINTS],
        })
    }

    /// Starts the next episode: offsets back to zero, the episode's own random stream.
    pub fn start_episode(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_add(self.episodes));
        self.episodes += 1;
        self.offset = [0.0; ARM_JOINTS];
    }

    /// Advances the offsets by `dt` seconds and returns them: an exact OU transition while
    /// `active`, else a fade towards zero with time constant [`SETTLE_S`].
    pub fn step(&mut self, dt: f64, active: bool) -> [f64; ARM_JOINTS] {
        if !active {
            let fade = (-dt / SETTLE_S).exp();
            for o in &mut self.offset {
                *o *= fade;
            }
            return self.offset;
        }
        let decay = (-dt / self.correlation_s).exp();
        let spread = self.sigma_rad * (1.0 - decay * decay).sqrt();
        for o in &mut self.offset {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            *o = *o * decay + spread * n;
        }
        self.offset
    }
}

#[cfg(test)]
mod tests {
    use super::Disturbance;

    #[test]
    fn offsets_have_the_stated_spread_and_correlation_and_replay_per_episode() {
        let (sigma, tau, dt) = (0.02, 0.5, 0.02);
        let mut d = Disturbance::new(sigma, tau, 7).unwrap();
        d.start_episode();
        let first: Vec<_> = (0..50).map(|_| d.step(dt, true)).collect();
        // The offsets start at zero and grow smoothly: one tick moves them far less than sigma.
        assert!(first[0].iter().all(|o| o.abs() < 0.5 * sigma));
        let mut xs = Vec::new();
        for _ in 0..200_000 {
            xs.push(d.step(dt, true)[0]);
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.1 * sigma, "mean {mean}");
        assert!((var.sqrt() / sigma - 1.0).abs() < 0.1, "std {}", var.sqrt());
        // Lag-one-correlation-time autocorrelation is e^-1.
        let lag = (tau / dt).round() as usize;
        let cov = xs
            .iter()
            .zip(&xs[lag..])
            .map(|(a, b)| (a - mean) * (b - mean))
            .sum::<f64>()
            / (n - lag as f64);
        assert!(
            (cov / var - (-1.0f64).exp()).abs() < 0.08,
            "autocorrelation {}",
            cov / var
        );
        // Inactive, the offset fades: under 1 % of what it was after 5 settle times.
        let before = d.step(dt, true);
        let mut after = before;
        for _ in 0..(5.0 * super::SETTLE_S / dt).ceil() as usize {
            after = d.step(dt, false);
        }
        for (a, b) in after.iter().zip(before) {
            assert!(a.abs() <= 0.01 * b.abs() + 1e-12, "{a} after {b}");
        }
        // Episode 0 of a fresh disturbance with the same seed replays; episode 1 differs.
        let mut again = Disturbance::new(sigma, tau, 7).unwrap();
        again.start_episode();
        assert_eq!(again.step(dt, true), first[0]);
        again.start_episode();
        assert_ne!(again.step(dt, true), first[0]);
        assert!(Disturbance::new(-1.0, tau, 0).is_err());
        assert!(Disturbance::new(sigma, 0.0, 0).is_err());
    }
}
