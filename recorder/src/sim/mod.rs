//! The simulated ALOHA2 station: a deterministic tabletop world, its tasks and scripted experts.

pub mod expert;
pub mod objects;
pub mod rollout;
pub mod settle;
pub mod tasks;
pub mod world;

pub use expert::ScriptedExpert;
pub use objects::{ObjectRole, ObjectShape};
pub use rollout::{RolloutOutcome, Tick, run_scripted};
pub use tasks::{Task, UnknownTask};
pub use world::{BodyPose, SimObject, SimWorld};
