//! `geomvla replay`: an episode played on the `frame`/`time` timelines, optionally with the
//! policy queried on the recorded observations and compared with what the demonstrator did
//! next.

use std::time::{Duration, Instant};

use crate::action_error::action_error;
use crate::cloud::DEFAULT_CLOUD_STRIDE;
use crate::debug_frame::{ActionError, StageTimings};
use crate::episode_source::EpisodeSource;
use crate::error::ViewerError;
use crate::rerun_log::Logger;
use crate::runtime::runner::PolicyRunner;

/// How to replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayOptions {
    /// Log every n-th step (1 = every control tick).
    pub every: usize,
    /// Query the policy every n steps; `None` = once per action chunk (its horizon), as the
    /// chunk would be executed before the next query.
    pub query_every: Option<usize>,
    /// Playback speed relative to the recording (`None` = as fast as possible, and then no
    /// frame is dropped: the replay waits for the logger).
    pub speed: Option<f64>,
    /// Seed of the policy's flow noise (query at step i uses `seed + i`).
    pub seed: u64,
    /// Pixel stride of the lifted cloud.
    pub cloud_stride: usize,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            every: 1,
            query_every: None,
            speed: None,
            seed: 0,
            cloud_stride: DEFAULT_CLOUD_STRIDE,
        }
    }
}

/// One policy query of a replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QueryResult {
    /// Step it was made at.
    pub frame: u64,
    /// Its error against the recorded future (none at the last step).
    pub error: Option<ActionError>,
    /// The error, over the same steps, of holding the pose and gripper of the query's step.
    pub holding_still: Option<ActionError>,
    /// Its stage timings.
    pub timings: StageTimings,
}

/// What a replay did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplaySummary {
    /// Steps in the episode.
    pub steps: usize,
    /// Frames handed to the logger.
    pub frames: usize,
    /// Policy queries, in order.
    pub queries: Vec<QueryResult>,
    /// Whether the checkpoint was trained (`None` without a policy).
    pub trained: Option<bool>,
    /// Mean points per lifted cloud.
    pub mean_cloud_points: f64,
    /// Wall time, seconds.
    pub wall_s: f64,
}

impl ReplaySummary {
    /// Mean of the per-query errors that exist.
    pub fn mean_error(&self) -> Option<ActionError> {
        mean_of(self.queries.iter().filter_map(|q| q.error.as_ref()))
    }

    /// Mean error of holding still at every query (the baseline of [`Self::mean_error`]).
    pub fn mean_holding_still_error(&self) -> Option<ActionError> {
        mean_of(self.queries.iter().filter_map(|q| q.holding_still.as_ref()))
    }

    /// Mean total query time, milliseconds.
    pub fn mean_query_ms(&self) -> Option<f64> {
        (!self.queries.is_empty()).then(|| {
            self.queries.iter().map(|q| q.timings.total_ms).sum::<f64>() / self.queries.len() as f64
        })
    }

    /// A few lines for the terminal and the demo's summary.
    pub fn text(&self) -> String {
        let mut s = format!(
            "replay: {} steps, {} frames logged, {:.0} cloud points per frame, {:.2} s\n",
            self.steps, self.frames, self.mean_cloud_points, self.wall_s
        );
        if let Some(trained) = self.trained {
            s += &format!(
                "policy: {} queries{}, {:.1} ms per query\n",
                self.queries.len(),
                if trained {
                    ""
                } else {
                    " (UNTRAINED random weights: errors are not meaningful)"
                },
                self.mean_query_ms().unwrap_or(0.0)
            );
            if let Some(e) = self.mean_error() {
                s += &format!(
                    "action error vs demonstration: {:.1} mm, {:.1} deg, gripper {:.3} (mean over {} steps)\n",
                    e.translation_m * 1e3,
                    e.rotation_deg,
                    e.gripper,
                    e.steps
                );
            }
            if let Some(e) = self.mean_holding_still_error() {
                s += &format!(
                    "holding still instead (the baseline to beat): {:.1} mm, {:.1} deg, gripper {:.3}\n",
                    e.translation_m * 1e3,
                    e.rotation_deg,
                    e.gripper
                );
            }
        }
        s
    }
}

/// The mean of per-query errors (`None` for none).
fn mean_of<'a>(errs: impl Iterator<Item = &'a ActionError>) -> Option<ActionError> {
    let errs: Vec<&ActionError> = errs.collect();
    if errs.is_empty() {
        return None;
    }
    let n = errs.len() as f64;
    Some(ActionError {
        translation_m: errs.iter().map(|e| e.translation_m).sum::<f64>() / n,
        rotation_deg: errs.iter().map(|e| e.rotation_deg).sum::<f64>() / n,
        gripper: errs.iter().map(|e| e.gripper).sum::<f64>() / n,
        steps: errs.iter().map(|e| e.steps).sum(),
    })
}

/// Replays `source` into `logger` (if any), querying `policy` (if any).
/// `progress(done, total)` is called after every logged frame.
pub fn replay(
    source: &EpisodeSource,
    policy: Option<&PolicyRunner>,
    logger: Option<&Logger>,
    options: &ReplayOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<ReplaySummary, ViewerError> {
    let started = Instant::now();
    let every = options.every.max(1);
    let horizon = policy.map_or(0, PolicyRunner::horizon);
    let query_every = options.query_every.unwrap_or(horizon.max(1)).max(1);
    let mut summary = ReplaySummary {
        steps: source.len(),
        trained: policy.map(PolicyRunner::trained),
        ..ReplaySummary::default()
    };
    if let (Some(l), Some(p)) = (logger, policy)
        && !p.trained()
    {
        l.text(
            0,
            0.0,
            "WARN",
            format!(
                "checkpoint {} has UNTRAINED (random) weights",
                p.dir().display()
            ),
        );
    }
    let mut cloud_points = 0usize;
    for i in 0..source.len() {
        let query = policy.is_some() && i % query_every == 0;
        if i % every != 0 && !query {
            continue;
        }
        let mut frame = source.frame(i, options.cloud_stride, horizon)?;
        if let (true, Some(p)) = (query, policy) {
            if p.reads_objects() {
                frame.objects = source.object_poses(i)?;
            }
            p.annotate(&mut frame, source.station(), options.seed + i as u64)?;
            let pf = frame
                .prediction
                .as_ref()
                .expect("annotate sets the prediction");
            let still = source.holding_still(i, horizon);
            summary.queries.push(QueryResult {
                frame: i as u64,
                error: frame.action_error,
                holding_still: action_error(&still, &frame.recorded_future),
                timings: pf.timings,
            });
        }
        cloud_points += frame.cloud.len();
        summary.frames += 1;
        if let Some(speed) = options.speed.filter(|s| *s > 0.0) {
            let due = started + Duration::from_secs_f64(frame.time_s / speed);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        if let Some(l) = logger {
            if options.speed.is_some() {
                l.submit(frame);
            } else {
                l.submit_blocking(frame);
            }
        }
        progress(i + 1, source.len());
    }
    summary.mean_cloud_points = cloud_points as f64 / summary.frames.max(1) as f64;
    summary.wall_s = started.elapsed().as_secs_f64();
    Ok(summary)
}
