//! geomvla-model: GeomVLA (Florence-2 + 3D scene trajectory denoiser + 3D action denoiser) in candle.

pub mod florence2;
pub mod layers;
