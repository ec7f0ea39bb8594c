//! One control tick: read the follower, read the leader, map and clamp, command the follower.

use nalgebra::Isometry3;
use thiserror::Error;

use super::TeleopMapping;
use crate::clock::JitterStats;
use crate::devices::leader::{Leader, LeaderError, LeaderInput};
use crate::devices::robot::Robot;
use crate::episode::{ArmSample, EpisodeError, Tick};
use crate::station::arm::{ArmError, JOINTS, JointState};

/// Errors of the control loop.
#[derive(Debug, Error)]
pub enum TeleopError {
    #[error("follower: {0}")]
    Follower(#[from] ArmError),
    #[error(transparent)]
    Leader(#[from] LeaderError),
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}

/// Everything that happened at one tick.
#[derive(Clone, Debug, PartialEq)]
pub struct TickRecord {
    pub stamp_ns: u64,
    /// Follower state measured at the start of the tick.
    pub follower: JointState,
    /// Leader state, where the leader has one.
    pub leader: Option<JointState>,
    /// Leader positions (leader space).
    pub leader_target: [f64; JOINTS],
    /// The clamped follower command sent.
    pub command: [f64; JOINTS],
    /// Why the leader's reading was rejected and the follower held (its last command sent
    /// again), if it was: a NaN or infinite leader position never becomes a goal.
    pub rejected: Option<String>,
    /// T_armbase_ee of the measured follower state.
    pub ee_pose: Option<Isometry3<f64>>,
    /// The leader finished its demonstration.
    pub leader_done: bool,
}

impl TickRecord {
    /// The episode tick of this record (one arm).
    pub fn to_tick(&self) -> Tick {
        Tick {
            stamp_ns: self.stamp_ns,
            arms: vec![ArmSample {
                follower: self.follower,
                leader: self.leader,
                action: Some(self.command),
                ee_pose: self.ee_pose,
            }],
        }
    }
}

/// Follower, leader and mapping, stepped once per tick by the recorder's control thread.
pub struct ControlLoop {
    pub robot: Box<dyn Robot>,
    pub leader: Box<dyn Leader>,
    pub mapping: TeleopMapping,
    last_command: Option<[f64; JOINTS]>,
    dt: f64,
}

impl ControlLoop {
    /// A loop at `control_hz` with the follower's limits, each step capped at one control
    /// period of the follower's velocity limits ([`Robot::control_limits`]).
    pub fn new(
        robot: Box<dyn Robot>,
        leader: Box<dyn Leader>,
        gripper: crate::station::GripperCalibration,
        control_hz: f64,
    ) -> Self {
        let limits = robot.control_limits(control_hz);
        Self {
            robot,
            leader,
            mapping: TeleopMapping { gripper, limits },
            last_command: None,
            dt: 1.0 / control_hz,
        }
    }

    /// The last command sent, or the measured position before the first one.
    fn previous(&mut self) -> Result<[f64; JOINTS], TeleopError> {
        match self.last_command {
            Some(c) => Ok(c),
            None => Ok(self.robot.read()?.position),
        }
    }

    /// Tells the leader an episode starts (the scene is prepared).
    pub fn start_episode(&mut self) -> Result<(), TeleopError> {
        let follower = self.robot.read()?;
        let command = self.previous()?;
        let input = LeaderInput {
            follower: &follower,
            command: &command,
            world: self.robot.world(),
            recording: true,
            dt: self.dt,
        };
        self.leader.start_episode(&input)?;
        Ok(())
    }

    /// Prepares the next scene (simulator: a new layout; the command restarts from the
    /// measured state).
    pub fn prepare_episode(&mut self, seed: u64) {
        self.robot.prepare_episode(seed);
        self.last_command = None;
    }

    /// One tick: read follower → read leader → map → clamp → command. A leader reading
    /// with a NaN or infinite position is rejected: the follower holds (the last command is
    /// sent again) and [`TickRecord::rejected`] says why.
    pub fn tick(&mut self, stamp_ns: u64, recording: bool) -> Result<TickRecord, TeleopError> {
        let follower = self.robot.read()?;
        let previous = match self.last_command {
            Some(c) => c,
            None => follower.position,
        };
        let input = LeaderInput {
            follower: &follower,
            command: &previous,
            world: self.robot.world(),
            recording,
            dt: self.dt,
        };
        let out = self.leader.read(&input)?;
        let (command, rejected) = match self.mapping.checked_command(&previous, &out.target) {
            Ok(c) => (c, None),
            Err(why) => (
                previous,
                Some(format!(
                    "leader {}: {why}; follower held",
                    self.leader.name()
                )),
            ),
        };
        self.robot.command(&command)?;
        self.last_command = Some(command);
        Ok(TickRecord {
            stamp_ns,
            follower,
            leader: out.state,
            leader_target: out.target,
            command,
            rejected,
            ee_pose: self.robot.ee_pose(&follower),
            leader_done: out.done,
        })
    }

    /// Holds the follower where it stands: its measured position, clamped to the limits, is
    /// commanded (the hold after a failure, rather than a follower left on a moving target).
    pub fn hold(&mut self) -> Result<(), TeleopError> {
        let present = self.robot.read()?.position;
        let target = self.mapping.limits.clamp_step(&present, &present);
        self.robot.command(&target)?;
        self.last_command = Some(target);
        Ok(())
    }

    /// Advances simulated time (after the tick's snapshot was taken).
    pub fn advance(&mut self) {
        self.robot.step();
    }
}

/// Timing of a control thread.
#[derive(Clone, Debug, Default)]
pub struct ControlReport {
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines skipped because a tick overran.
    pub skipped: u64,
    /// Measured period jitter of every tick.
    pub jitter: JitterStats,
    /// Ticks the writer dropped.
    pub dropped_ticks: u64,
    /// Ticks whose leader reading was rejected (NaN or infinite) and the follower held.
    pub rejected_ticks: u64,
    /// Why the first rejected tick was rejected.
    pub first_rejection: Option<String>,
    /// `Ok` when the loop ran under `SCHED_FIFO`, else why it could not (real-time pacing
    /// only; `None` in simulated time).
    pub realtime: Option<Result<(), String>>,
}
