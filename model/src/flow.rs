//! Rectified-flow conventions shared by the trajectory and action denoisers.
//!
//! We follow the paper: flow time `τ = 0` is Gaussian noise and `τ = 1` is data, with the
//! linear interpolant `x_τ = (1-τ)·x₀ + τ·x₁` and the velocity target `u* = x₁ - x₀`.
//! (3D FlowMatch Actor uses the opposite direction; everything here uses this one.)
//! Sampling integrates `dx/dτ = u_θ(x_τ, τ)` from `τ = 0` to `τ = 1` with explicit Euler steps.

use candle_core::{D, DType, Result, Tensor};

/// `x_τ = (1-τ)·noise + τ·data`; `tau` has shape `(B,)` and broadcasts over the other dims.
pub fn interpolate(noise: &Tensor, data: &Tensor, tau: &Tensor) -> Result<Tensor> {
    let tau = broadcastable_time(tau, data.rank())?;
    let one_minus = tau.affine(-1.0, 1.0)?;
    noise
        .broadcast_mul(&one_minus)?
        .add(&data.broadcast_mul(&tau)?)
}

/// The rectified-flow velocity target `u* = data - noise`.
pub fn target_velocity(noise: &Tensor, data: &Tensor) -> Result<Tensor> {
    data - noise
}

/// Integrates `dx/dτ = velocity(x, τ)` from `τ = 0` to 1 in `steps` equal Euler steps.
///
/// `velocity` receives the current state and a `(B,)` tensor of flow times.
pub fn euler_sample<F>(noise: &Tensor, steps: usize, mut velocity: F) -> Result<Tensor>
where
    F: FnMut(&Tensor, &Tensor) -> Result<Tensor>,
{
    let steps = steps.max(1);
    let batch = noise.dim(0)?;
    let dt = 1.0 / steps as f64;
    let mut x = noise.clone();
    for s in 0..steps {
        let tau =
            Tensor::full((s as f64 * dt) as f32, batch, noise.device())?.to_dtype(noise.dtype())?;
        let v = velocity(&x, &tau)?;
        x = (x + (v * dt)?)?;
    }
    Ok(x)
}

/// Sinusoidal embedding of flow times `t: (B,)` in `[0, 1]` → `(B, dim)`.
///
/// Times are scaled by 1000 (as diffusion-transformer timestep embeddings) so that the
/// frequencies `1000·t·10000^(-2i/dim)` span the unit interval; the first half of the output
/// is `cos`, the second `sin`.
pub fn sinusoidal_embedding(t: &Tensor, dim: usize) -> Result<Tensor> {
    let half = dim / 2;
    let device = t.device();
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(10000f64.ln()) * i as f64 / half as f64).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), device)?.to_dtype(t.dtype())?;
    let args = (t.unsqueeze(D::Minus1)? * 1000.0)?.broadcast_mul(&freqs)?;
    let emb = Tensor::cat(&[args.cos()?, args.sin()?], D::Minus1)?;
    if dim % 2 == 1 {
        let pad = Tensor::zeros((t.dim(0)?, 1), t.dtype(), device)?;
        Tensor::cat(&[emb, pad], D::Minus1)
    } else {
        Ok(emb)
    }
}

fn broadcastable_time(tau: &Tensor, rank: usize) -> Result<Tensor> {
    let b = tau.dim(0)?;
    let mut shape = vec![b];
    shape.resize(rank, 1);
    tau.reshape(shape)
}

/// Convenience: a `(B,)` f32 tensor filled with one flow time.
pub fn constant_time(value: f64, batch: usize, device: &candle_core::Device) -> Result<Tensor> {
    Tensor::full(value as f32, batch, device)?.to_dtype(DType::F32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn euler_with_exact_velocity_reaches_data() -> Result<()> {
        let dev = Device::Cpu;
        let noise = Tensor::new(&[[0.5f32, -1.0], [2.0, 0.0]], &dev)?;
        let data = Tensor::new(&[[1.0f32, 1.0], [-1.0, 3.0]], &dev)?;
        let u = target_velocity(&noise, &data)?;
        let out = euler_sample(&noise, 7, |_, _| Ok(u.clone()))?;
        let err = (out - &data)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(err < 1e-5);
        let tau = Tensor::new(&[0.0f32, 1.0], &dev)?;
        let x = interpolate(&noise, &data, &tau)?;
        assert_eq!(x.to_vec2::<f32>()?, vec![vec![0.5, -1.0], vec![-1.0, 3.0]]);
        Ok(())
    }

    #[test]
    fn sinusoidal_embedding_shape_and_origin() -> Result<()> {
        let dev = Device::Cpu;
        let e = sinusoidal_embedding(&Tensor::new(&[0.0f32, 0.5], &dev)?, 8)?;
        assert_eq!(e.dims(), &[2, 8]);
        let row0 = e.get(0)?.to_vec1::<f32>()?;
        assert_eq!(&row0[..4], &[1.0; 4]);
        assert_eq!(&row0[4..], &[0.0; 4]);
        Ok(())
    }
}
