//! geomvla-model: GeomVLA (Florence-2 + 3D scene trajectory denoiser + 3D action denoiser) in candle.

pub mod action;
pub mod allocator;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod florence2;
pub mod flow;
pub mod joint;
pub mod layers;
pub mod lifting;
pub mod morton;
pub mod motion;
pub mod observation;
pub mod policy;
pub mod profile;
pub mod rope3d;
pub mod rotation;
pub mod semantic;
pub mod train;
pub mod trajectory;
