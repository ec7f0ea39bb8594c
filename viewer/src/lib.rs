//! geomvla-viewer: Rerun logging and the offscreen 3D renderer of the visual debugger.
//!
//! Converts recorder episodes into model observations, queries the policy and turns what it
//! saw and predicted into [`debug_frame::DebugFrame`]s, which the Rerun logger, the GUI and the
//! headless snapshots draw.
pub use geomvla_model as model;
pub use geomvla_recorder as recorder;

pub mod action_error;
pub mod anchor_bodies;
pub mod body_poses;
pub mod calibration_overlay;
pub mod cloud;
pub mod debug_frame;
pub mod episode_source;
pub mod error;
pub mod palette;
pub mod prediction_compare;
pub mod render3d;
pub mod rerun_log;
pub mod robot_pose;
pub mod runtime;
pub mod training_samples;

pub use error::ViewerError;
