//! A recording session, the one code path behind `geomvla record` (and a future GUI): the
//! control thread runs the teleop loop at the control rate and drives the [`Lifecycle`];
//! camera threads capture frames; every kept episode is one `episode_NNNNNN.mcap` in a
//! [`Session`] directory with its index line.
//!
//! Pacing: [`Pacing::RealTime`] (default) paces ticks by the wall clock at the station's
//! control rate and lets cameras run at `camera_hz` on their own clocks. [`Pacing::Simulated`]
//! (simulated station only, for unattended dataset generation) runs as fast as the CPU allows:
//! stamps advance by exactly one period per tick and the cameras render in lockstep on the
//! ticks where they are due, so the data equal a real-time run without drops.
//!
//! The parts: the [`Recorder`] that sets a session up and joins its threads (`recorder`), the
//! control thread's loop and episode bookkeeping (`control`), what it does on each lifecycle
//! action (`actions`), the simulated world it publishes and records each tick (`world`), and
//! the results of joined threads (`threads`).
//!
//! [`Lifecycle`]: crate::lifecycle::Lifecycle
//! [`Session`]: crate::episode::Session

use std::path::PathBuf;

use thiserror::Error;

use crate::clock::Pacing;
use crate::devices::cameras::CameraStats;
use crate::episode::{EpisodeError, IndexEntry, WriterOptions};
use crate::lifecycle::LifecycleConfig;
use crate::sim::Task;
use crate::teleop::{ControlReport, TeleopError};

mod actions;
mod control_thread;
mod preview;
mod recorder;
mod threads;
mod world_log;

pub use recorder::Recorder;
pub use threads::joined_camera;

/// Name of the station base frame in `/tf`.
pub const BASE_FRAME: &str = "base";

/// Errors of a recording session.
#[derive(Debug, Error)]
pub enum RecordError {
    #[error(transparent)]
    Teleop(#[from] TeleopError),
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    #[error("{0}")]
    Setup(String),
    #[error("a recorder thread panicked: {0}")]
    Thread(String),
    /// The episode writer failed mid-episode; the episode was ended and indexed with the
    /// error, the follower held and the session stopped.
    #[error("episode {episode} stopped: {message}; the follower holds, the session stopped")]
    Writer { episode: u32, message: String },
}

/// What a session records.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    /// Task name stored in every episode.
    pub task: String,
    /// Instruction stored in every episode.
    pub instruction: String,
    /// Simulated task: its layouts and success predicate (for unmarked episodes).
    pub sim_task: Option<Task>,
    /// Robot name stored in the episodes (`aloha2-sim`, `aloha2`).
    pub robot: String,
    /// Episode slot k of a simulated session uses the layout of seed `seed + k`.
    pub seed: u64,
    pub lifecycle: LifecycleConfig,
    pub pacing: Pacing,
    pub writer: WriterOptions,
    /// `false`: run everything but write no MCAP (benchmark baseline).
    pub write: bool,
    /// Session directory.
    pub out: PathBuf,
}

/// Progress reports for a UI.
#[derive(Clone, Debug, PartialEq)]
pub enum RecorderStatus {
    /// At start: episode files the session's index does not know (cut off by a crash); they
    /// are kept as they are and new episodes are numbered after them.
    Unindexed(Vec<String>),
    Countdown {
        slot: u32,
    },
    Recording {
        episode: u32,
    },
    Saved(IndexEntry),
    /// The writer failed: the episode ended early (indexed with the error) and the session
    /// stops with the follower holding.
    Failed(IndexEntry),
    Discarded {
        episode: u32,
    },
    Reset,
    Stopped,
}

/// What a finished session did.
#[derive(Clone, Debug)]
pub struct SessionReport {
    pub dir: PathBuf,
    /// The index after the session.
    pub episodes: Vec<IndexEntry>,
    pub control: ControlReport,
    pub cameras: Vec<CameraStats>,
}
