//! geomvla-viewer: Rerun logging and the offscreen 3D renderer of the visual debugger.
//!
//! Converts recorder episodes into model observations, queries the policy and turns what it
//! saw and predicted into [`debug_frame::DebugFrame`]s, which the Rerun logger, the GUI and the
//! headless snapshots draw.
pub use geomvla_model as model;
pub use geomvla_recorder as recorder;

pub mod debug_frame;
pub mod render3d;
