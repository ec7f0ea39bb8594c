//! Training noise on the scene tokens the action denoiser reads
//! ([`super::GeomVla::with_feature_noise`]): a policy trained on frozen features otherwise
//! keys its chunk on feature details that camera noise or JPEG change.

use candle_core::{D, Result, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::normal;

/// The stream of a sample's seed the noise is drawn from, apart from the flow noise and times.
const FEATURE_NOISE_STREAM: u64 = 3;

/// `tokens: (B, N, D)` plus Gaussian noise of `sigma` times each token's standard deviation
/// over its channels (the scale carries no gradient), drawn from `ChaCha8Rng(seed)` on a
/// stream of its own; `tokens` unchanged when `sigma` is 0.
pub(super) fn feature_noise(tokens: &Tensor, sigma: f64, seed: u64) -> Result<Tensor> {
    if sigma <= 0.0 {
        return Ok(tokens.clone());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(FEATURE_NOISE_STREAM);
    let fixed = tokens.detach();
    let spread = fixed
        .broadcast_sub(&fixed.mean_keepdim(D::Minus1)?)?
        .sqr()?
        .mean_keepdim(D::Minus1)?
        .sqrt()?;
    let eps = normal(&mut rng, tokens.dims(), tokens.device())?;
    tokens + eps.broadcast_mul(&(spread * sigma)?)?
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::{Device, Var};

    /// Tokens whose spreads differ by a factor of 100: the noise follows each one's spread,
    /// passes the gradient through unchanged, and repeats per seed.
    #[test]
    fn the_noise_is_sigma_times_each_tokens_spread_and_repeats_per_seed() {
        let dev = Device::Cpu;
        let (n, d) = (4, 4096);
        let scales = [0.01f32, 0.1, 1.0, 0.5];
        let v: Vec<f32> = (0..n * d)
            .map(|i| scales[i / d] * (((i * 7919) % 1000) as f32 / 500.0 - 1.0) + 3.0)
            .collect();
        let tokens = Var::from_vec(v, (1, n, d), &dev).unwrap();
        let noisy = feature_noise(tokens.as_tensor(), 0.5, 9).unwrap();
        let diff = (&noisy - tokens.as_tensor()).unwrap().squeeze(0).unwrap();
        let x = tokens.as_tensor().squeeze(0).unwrap();
        let centred = x.broadcast_sub(&x.mean_keepdim(1).unwrap()).unwrap();
        // Per token, the root mean square over its channels.
        let rms = |t: &Tensor| -> Vec<f32> {
            t.sqr()
                .unwrap()
                .mean(1)
                .unwrap()
                .sqrt()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let (spread, noise) = (rms(&centred), rms(&diff));
        for k in 0..n {
            let ratio = noise[k] / spread[k];
            assert!(
                (ratio - 0.5).abs() < 0.03,
                "token {k}: noise / spread = {ratio}"
            );
        }
        let again = feature_noise(tokens.as_tensor(), 0.5, 9).unwrap();
        let other = feature_noise(tokens.as_tensor(), 0.5, 10).unwrap();
        let same = |a: &Tensor, b: &Tensor| {
            (a - b)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                == 0.0
        };
        assert!(same(&noisy, &again));
        assert!(!same(&noisy, &other));
        assert!(same(
            &feature_noise(tokens.as_tensor(), 0.0, 9).unwrap(),
            tokens.as_tensor()
        ));
        let grads = noisy.sum_all().unwrap().backward().unwrap();
        let g = grads.get(tokens.as_tensor()).unwrap();
        let ones = g.ones_like().unwrap();
        assert!(same(g, &ones), "the gradient reaches the tokens unchanged");
    }
}
