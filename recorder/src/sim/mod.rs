//! The simulated ALOHA2 station: a deterministic tabletop world, its tasks and scripted experts.

pub mod expert;
pub mod goals;
pub mod objects;
pub mod raster;
pub mod rollout;
pub mod settle;
pub mod station_cameras;
pub mod tasks;
pub mod tracks;
pub mod world;

pub use expert::ScriptedExpert;
pub use objects::{ObjectRole, ObjectShape, SimObject};
pub use rollout::{RolloutOutcome, RolloutTick, camera_due, run_scripted};
pub use station_cameras::{SimCameraError, StationCameras};
pub use tasks::{Task, UnknownTask};
pub use world::{BodyPose, SimWorld};
