//! The robot model: URDF loading, forward kinematics and inverse kinematics of one arm.

mod ik;
mod model;

pub use ik::{IkError, IkOptions};
pub use model::{ArmModel, Joint, JointKind, Link, RobotError, Shape, Visual};
