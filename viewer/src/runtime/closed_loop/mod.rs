//! `geomvla run`: the policy in closed loop on a robot — the simulated station or a real
//! follower. Each query's action chunk is executed (through IK, clamped to the joint limits
//! and the per-tick step limit) before the next query, as in the paper. On a real robot the
//! loop runs at the control rate, `N` ends an episode, `S`/`F` mark it and `Q`/Esc is the
//! emergency stop: the follower holds its position and the run ends.
//!
//! This file holds a run's settings and outcome and the runs of many episodes ([`run_sim`],
//! [`run_robot`]); beside it are one episode's loop (`episode`), the joint targets of a chunk
//! step (`targets`), the progress of a simulated episode (`progress`), temporal ensembling
//! ([`ensemble`]) and the camera frames ([`camera_feed`]).

pub mod camera_feed;
pub mod ensemble;
mod episode;
mod progress;
mod targets;

use geomvla_recorder::clock::{Clock, Pacing, Ticker};
use geomvla_recorder::devices::robot::{Robot, SimRobot};
use geomvla_recorder::lifecycle::EventSource;
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;

use crate::cloud::DEFAULT_CLOUD_STRIDE;
use crate::error::ViewerError;
use crate::rerun_log::Logger;
use crate::runtime::runner::PolicyRunner;
pub use camera_feed::{CameraFeed, LiveFrames, SimFrames, camera_pose};
pub use ensemble::TemporalEnsemble;
pub use episode::run_episode;
use episode::{Keys, poll};
pub use progress::{FirstClose, SimProgress};
pub use targets::joint_targets;

/// Settings of a closed-loop run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunOptions {
    /// Episodes to run; simulated episode `e` uses layout seed `seed + e`.
    pub episodes: usize,
    /// First layout seed (also seeds the policy's flow noise).
    pub seed: u64,
    /// End an episode after this many control steps.
    pub max_steps: usize,
    /// Steps of each chunk to execute before the next query (`None` = the whole chunk, or
    /// one step with `ensemble`).
    pub execute: Option<usize>,
    /// Temporal ensembling with this decay `m` (see [`TemporalEnsemble`]): each step's
    /// command is the weighted mean of every overlapping chunk's prediction for it.
    pub ensemble: Option<f64>,
    /// Pixel stride of the lifted cloud that is logged.
    pub cloud_stride: usize,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            episodes: 1,
            seed: 0,
            max_steps: 1500,
            execute: None,
            ensemble: None,
            cloud_stride: DEFAULT_CLOUD_STRIDE,
        }
    }
}

/// How one closed-loop episode ended.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// Layout seed (simulation) or episode number (real robot).
    pub seed: u64,
    /// The task's success predicate (simulation) or the operator's mark (real robot).
    pub success: bool,
    /// Control steps executed.
    pub steps: usize,
    /// Policy queries made.
    pub queries: usize,
    /// Mean policy query time, milliseconds.
    pub mean_query_ms: f64,
    /// Steps whose IK target was not reached exactly (the closest pose was commanded).
    pub ik_misses: usize,
    /// Queries that left a camera view out for lack of valid depth (the policy acted on the
    /// others; each warning was logged).
    pub views_dropped: usize,
    /// Why the episode stopped early (the policy refused an observation), if it did.
    pub aborted: Option<String>,
    /// The emergency stop was pressed: the follower holds and the run ends.
    pub emergency_stop: bool,
    /// What the emergency stop did to the follower, when it was pressed: held at its
    /// present position, or why that failed and what the failure action did instead.
    pub stop_action: Option<String>,
    /// How close the episode came, on the simulated station: see [`SimProgress`].
    pub progress: Option<SimProgress>,
}

/// One robot, its cameras and (for real robots) the operator's keys.
pub struct LoopRobot<'a> {
    /// The follower (arm 0 of `station`).
    pub robot: &'a mut dyn Robot,
    /// Its cameras.
    pub frames: &'a mut dyn CameraFeed,
    /// Keys: `Next`, `MarkSuccess`/`MarkFailure`, `Stop` (emergency stop).
    pub events: Option<&'a mut dyn EventSource>,
    /// Real time for hardware, simulated time for the simulator.
    pub pacing: Pacing,
    /// The station (cameras, arm calibration).
    pub station: &'a StationConfig,
}

fn check_arms(policy: &PolicyRunner, station: &StationConfig) -> Result<(), ViewerError> {
    let arms = policy.checkpoint().config.action.arms;
    if arms != 1 {
        return Err(ViewerError::Policy {
            checkpoint: policy.dir().clone(),
            message: format!(
                "closed-loop runs drive one follower arm; this model controls {arms} (station `{}`)",
                station.name
            ),
        });
    }
    Ok(())
}

/// Runs `policy` on the simulated station's `task` for `options.episodes` episodes, logging
/// to `logger` (frames are dropped, never waited for, when it falls behind). `on_episode`
/// sees each outcome.
pub fn run_sim(
    station: &StationConfig,
    task: Task,
    policy: &PolicyRunner,
    logger: Option<&Logger>,
    options: &RunOptions,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>, ViewerError> {
    check_arms(policy, station)?;
    let mut outcomes = Vec::new();
    let mut frame_no = 0u64;
    for e in 0..options.episodes {
        let seed = options.seed + e as u64;
        let mut robot = SimRobot::new(station.clone(), task, seed);
        let mut frames = SimFrames::default();
        if let Some(l) = logger {
            l.text(
                frame_no,
                frame_no as f64 / station.control_hz,
                "INFO",
                format!("episode {e}: {} (seed {seed})", task.instruction()),
            );
        }
        let mut r = LoopRobot {
            robot: &mut robot,
            frames: &mut frames,
            events: None,
            pacing: Pacing::Simulated,
            station,
        };
        let success = |r: &dyn Robot| r.world().map(|w| task.success(w));
        let out = run_episode(
            &mut r,
            policy,
            logger,
            options,
            task.instruction(),
            seed,
            &mut frame_no,
            &success,
        )?;
        on_episode(&out);
        outcomes.push(out);
    }
    Ok(outcomes)
}

/// Runs `policy` on a real follower in real time. Between episodes the follower holds while
/// the operator resets the scene and presses `N`; `Q`/Esc stops at once.
pub fn run_robot(
    r: &mut LoopRobot,
    instruction: &str,
    policy: &PolicyRunner,
    logger: Option<&Logger>,
    options: &RunOptions,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>, ViewerError> {
    check_arms(policy, r.station)?;
    let mut outcomes = Vec::new();
    let mut frame_no = 0u64;
    for e in 0..options.episodes {
        if e > 0 {
            // Wait for the operator: N starts the next episode, Q stops.
            let mut keys = Keys::default();
            let mut ticker = Ticker::new(Clock::new(), r.station.control_hz, r.pacing);
            while !keys.next && !keys.stop {
                ticker.wait();
                poll(&mut r.events, &mut keys);
                if r.events.is_none() {
                    keys.next = true;
                }
            }
            if keys.stop {
                break;
            }
        }
        let out = run_episode(
            r,
            policy,
            logger,
            options,
            instruction,
            e as u64,
            &mut frame_no,
            &|_| None,
        )?;
        let stop = out.emergency_stop;
        on_episode(&out);
        outcomes.push(out);
        if stop {
            break;
        }
    }
    Ok(outcomes)
}
