//! Leaders: what produces the leader joint positions the control loop maps onto the follower.
//! The real ALOHA leader arm ([`ArmLeader`]), the scripted expert on the simulated station
//! ([`ScriptedLeader`], optionally pushed off its path by a [`Disturbance`]), the calibration
//! sweep ([`SweepLeader`]), and end-effector teleoperation through IK ([`CartesianLeader`]) fed by
//! a gamepad ([`gamepad::GamepadSource`]) or the terminal keyboard ([`keyboard::KeyboardSource`]).
//! Keyboard keys and gamepad buttons also produce [`LifecycleEvent`]s.

pub mod arm_leader;
pub mod cartesian;
pub mod disturbance;
pub mod gamepad;
pub mod keyboard;
pub mod scripted;
pub mod sweep;

pub use arm_leader::ArmLeader;
pub use cartesian::{CartesianCommand, CartesianLeader, CartesianSource};
pub use disturbance::Disturbance;
pub use scripted::ScriptedLeader;
pub use sweep::SweepLeader;

use thiserror::Error;

use crate::lifecycle::LifecycleEvent;
use crate::sim::SimWorld;
use crate::station::arm::{ArmError, JOINTS, JointState};

/// Errors of a leader.
#[derive(Debug, Error)]
pub enum LeaderError {
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The leader cannot run in this setup (for example the scripted expert without a
    /// simulated world).
    #[error("leader {leader}: {message}")]
    Unsupported { leader: String, message: String },
    /// An input device failed.
    #[error("leader {leader}: input device: {message}")]
    Device { leader: String, message: String },
}

/// What a leader sees at a tick.
pub struct LeaderInput<'a> {
    /// Measured follower state.
    pub follower: &'a JointState,
    /// The last follower command sent (follower space).
    pub command: &'a [f64; JOINTS],
    /// The simulated world, on the simulated station.
    pub world: Option<&'a SimWorld>,
    /// Whether the tick is recorded (scripted experts only act while recording).
    pub recording: bool,
    /// Control period (s).
    pub dt: f64,
}

/// A leader's output at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LeaderOutput {
    /// Leader joint positions (leader space: the gripper is the leader's gripper angle).
    pub target: [f64; JOINTS],
    /// The leader arm's measured state, where there is a leader arm.
    pub state: Option<JointState>,
    /// The leader has finished its demonstration (scripted expert done or given up).
    pub done: bool,
}

/// A source of leader joint positions, polled once per control tick.
pub trait Leader: Send {
    /// Name for messages.
    fn name(&self) -> &str;
    /// Called when an episode's recording starts (the scene is already prepared).
    fn start_episode(&mut self, _input: &LeaderInput) -> Result<(), LeaderError> {
        Ok(())
    }
    /// The leader positions for this tick.
    fn read(&mut self, input: &LeaderInput) -> Result<LeaderOutput, LeaderError>;
    /// Lifecycle events from the leader's input device (keys, buttons) since the last poll.
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        Vec::new()
    }
}
