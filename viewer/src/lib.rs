//! geomvla-viewer: Rerun logging and the offscreen 3D renderer (issues 5 and 6).
//!
//! Converts recorder episodes into model observations and draws what the policy saw and
//! predicted.
pub use geomvla_model as model;
pub use geomvla_recorder as recorder;
