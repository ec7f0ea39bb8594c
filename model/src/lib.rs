//! geomvla-model: GeomVLA (Florence-2 + 3D scene trajectory denoiser + 3D action denoiser) in candle.

pub mod action;
pub mod florence2;
pub mod flow;
pub mod joint;
pub mod layers;
pub mod motion;
pub mod rope3d;
pub mod rotation;
