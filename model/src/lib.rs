//! geomvla-model: GeomVLA (Florence-2 + 3D scene trajectory denoiser + 3D action denoiser) in candle.

pub mod error;
pub mod flow;
pub mod layers;
pub mod lifting;
pub mod morton;
pub mod observation;
pub mod trajectory;
