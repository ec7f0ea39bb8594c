//! `geomvla eval`: closed-loop success on seeded simulated layouts (`sim`), 3D error of the
//! predicted anchor trajectories on held-out episodes with the matched and a mismatched
//! instruction (`traj`), replay action errors (`actions`), whether the policy reads its views
//! (`views`) and what a semantic-stage checkpoint's tokens name (`semantic`). Each prints JSON
//! on stdout.

pub mod semantic;
pub mod views;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::policy::{Prediction, StepOptions};
use geomvla_model::train::Sample;
use geomvla_recorder::sim::Task;
use geomvla_viewer::debug_frame::ActionError;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::rerun_log::{
    DEFAULT_QUEUE, FrameLogOptions, Logger, SinkSpec, blueprint, open_sink,
};
use geomvla_viewer::runtime::closed_loop::{EpisodeOutcome, RunOptions, run_sim};
use geomvla_viewer::runtime::replay::{ReplayOptions, replay};
use geomvla_viewer::training_samples::{ActionSource, TrackSource, session_episodes};
use serde_json::{Value, json};

use crate::train_data::samples_for;

/// A target point counts as moving when it ends this far from its anchor, metres.
pub const MOVING_THRESHOLD_M: f64 = 0.01;

/// `geomvla eval` commands.
#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Closed-loop success on seeded layouts of a simulated task.
    Sim(EvalSimArgs),
    /// Trajectory errors of the anchors' predicted 3D tracks on held-out episodes.
    Traj(EvalDataArgs),
    /// Replay action errors (mm, degrees, gripper) on held-out episodes.
    Actions(EvalDataArgs),
    /// Does the policy look? Each held-out episode's views swapped in for another's at the
    /// same sample index: how far the chunk's endpoint moves, against how far the
    /// demonstrations differ.
    Views(EvalDataArgs),
    /// What a semantic-stage checkpoint's patch tokens name on held-out simulated episodes:
    /// its classifier's cross-entropy and object recall against the body-id images, and its
    /// geometry regressor's heading and centre-offset errors.
    Semantic(EvalDataArgs),
}

/// `geomvla eval sim`.
#[derive(Args, Debug)]
pub struct EvalSimArgs {
    /// Checkpoint directory (default: the built-in trained `sim` policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    #[arg(long, default_value = "stack_blocks")]
    pub task: String,
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// First layout seed (use seeds never recorded for training).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Give up an episode after this many control steps.
    #[arg(long, default_value_t = 900)]
    pub max_steps: usize,
    /// Steps of each action chunk executed before the next query (default: all; one with
    /// `--temporal-ensemble`).
    #[arg(long)]
    pub execute: Option<usize>,
    /// Temporal ensembling (ACT): query every `--execute` steps and command the weighted
    /// mean of the overlapping chunks' predictions, the `i`-th oldest weighted `exp(−M·i)`.
    #[arg(long, value_name = "M", value_parser = ensemble_decay)]
    pub temporal_ensemble: Option<f64>,
    /// Station TOML (default: the built-in simulated station).
    #[arg(long)]
    pub station: Option<PathBuf>,
    /// Stream the episodes to Rerun: spawn, connect[=URL], save=FILE.rrd, serve.
    #[arg(long)]
    pub rerun: Option<SinkSpec>,
}

/// `geomvla eval traj` / `eval actions` / `eval views`.
#[derive(Args, Debug)]
pub struct EvalDataArgs {
    /// Checkpoint directory (default: the built-in trained `sim` policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Held-out session directories (or episode files).
    #[arg(long = "data", value_name = "DIR", required = true)]
    pub data: Vec<PathBuf>,
    /// `traj`, `views`: one sample every N front-camera frames.
    #[arg(long, default_value_t = 9)]
    pub frame_stride: usize,
    /// Seed of the flow noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `traj`: the instruction swapped in for the mismatched-instruction test (default: the
    /// instruction of another simulated task).
    #[arg(long)]
    pub mismatched: Option<String>,
}

/// `--temporal-ensemble M`: a finite decay, at least 0.
pub fn ensemble_decay(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(m) if m.is_finite() && m >= 0.0 => Ok(m),
        _ => Err(format!("the decay must be a finite number ≥ 0, got `{s}`")),
    }
}

/// Runs an eval command; returns the JSON to print.
pub fn run(command: EvalCommand) -> Result<String> {
    let v = match command {
        EvalCommand::Sim(a) => eval_sim(&a)?,
        EvalCommand::Traj(a) => eval_traj(&a)?,
        EvalCommand::Actions(a) => eval_actions(&a)?,
        EvalCommand::Views(a) => views::eval_views(&a)?,
        EvalCommand::Semantic(a) => semantic::eval_semantic(&a)?,
    };
    Ok(serde_json::to_string_pretty(&v)? + "\n")
}

/// The held-out samples of `a.data` for `cfg`: every `a.frame_stride`-th front frame, the
/// follower's actions, no tracks.
fn held_out_samples(cfg: &GeomVlaConfig, a: &EvalDataArgs) -> Result<Vec<Sample>> {
    samples_for(
        cfg,
        &a.data,
        a.frame_stride,
        TrackSource::None,
        ActionSource::Follower,
        2,
    )
}

/// Mean of `values`; `None` when there are none.
fn mean_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

fn eval_sim(a: &EvalSimArgs) -> Result<Value> {
    let station = crate::station::load_station(a.station.as_deref())?;
    let task = Task::from_name(&a.task)?;
    let policy = crate::policy_source::policy_or_builtin(a.policy.as_deref())?
        .with_display_trajectories(a.rerun.is_some());
    let logger = match &a.rerun {
        Some(spec) => {
            let cameras: Vec<String> = station.cameras.iter().map(|c| c.name.clone()).collect();
            let arms: Vec<String> = station.arms.iter().map(|c| c.name.clone()).collect();
            let opened = open_sink(
                spec,
                &format!("eval-{}-seed{}", a.task, a.seed),
                blueprint(&cameras, &arms),
            )?;
            Some(Logger::start(
                opened.rec,
                FrameLogOptions::default(),
                DEFAULT_QUEUE,
            ))
        }
        None => None,
    };
    let options = RunOptions {
        episodes: a.episodes,
        seed: a.seed,
        max_steps: a.max_steps,
        execute: a.execute,
        ensemble: a.temporal_ensemble,
        cloud_stride: geomvla_viewer::cloud::DEFAULT_CLOUD_STRIDE,
    };
    let outcomes = run_sim(
        &station,
        task,
        &policy,
        logger.as_ref(),
        &options,
        |o: &EpisodeOutcome| {
            eprintln!(
                "seed {}: {} after {} steps{}",
                o.seed,
                if o.success { "success" } else { "failure" },
                o.steps,
                o.progress.map_or(String::new(), |p| format!(
                    " (tool moved up to {:.1} cm from its start, came within {:.1} cm of an \
                     object, {}, held one for {} steps)",
                    p.farthest_from_start_m * 100.0,
                    p.closest_approach_m * 100.0,
                    match (p.first_close_m, p.first_close_in_tool) {
                        (Some(d), Some(f)) => format!(
                            "first closed the gripper {:.1} cm from one, at ({:.0}, {:.0}, \
                             {:.0}) mm in the tool frame and {:.0} mm across the fingers",
                            d * 100.0,
                            f.offset_m[0] * 1e3,
                            f.offset_m[1] * 1e3,
                            f.offset_m[2] * 1e3,
                            2e3 * f.half_width_m
                        ),
                        _ => "never closed the gripper".to_string(),
                    },
                    p.steps_holding
                ))
            );
        },
    )?;
    if let Some(l) = logger {
        l.finish()?;
    }
    let ok = outcomes.iter().filter(|o| o.success).count();
    Ok(json!({
        "policy": policy.dir().display().to_string(),
        "trained": policy.trained(),
        "task": task.name(),
        "seeds": [a.seed, a.seed + a.episodes as u64 - 1],
        "max_steps": a.max_steps,
        "execute": a.execute,
        "temporal_ensemble": a.temporal_ensemble,
        "successes": ok,
        "episodes": outcomes.len(),
        "success_rate": ok as f64 / outcomes.len().max(1) as f64,
        "mean_closest_approach_m": mean_of(outcomes.iter().filter_map(|o| o.progress.map(|p| p.closest_approach_m))),
        "mean_farthest_from_start_m": mean_of(outcomes.iter().filter_map(|o| o.progress.map(|p| p.farthest_from_start_m))),
        "mean_first_close_m": mean_of(outcomes.iter().filter_map(|o| o.progress.and_then(|p| p.first_close_m))),
        "episodes_closing_the_gripper": outcomes
            .iter()
            .filter(|o| o.progress.is_some_and(|p| p.first_close_m.is_some()))
            .count(),
        "episodes_holding_an_object": outcomes
            .iter()
            .filter(|o| o.progress.is_some_and(|p| p.steps_holding > 0))
            .count(),
        "per_episode": outcomes.iter().map(|o| json!({
            "seed": o.seed,
            "success": o.success,
            "steps": o.steps,
            "queries": o.queries,
            "mean_query_ms": o.mean_query_ms,
            "ik_misses": o.ik_misses,
            "queries_with_a_view_dropped": o.views_dropped,
            "closest_approach_m": o.progress.map(|p| p.closest_approach_m),
            "farthest_from_start_m": o.progress.map(|p| p.farthest_from_start_m),
            "steps_holding_an_object": o.progress.map(|p| p.steps_holding),
            "first_close_m": o.progress.and_then(|p| p.first_close_m),
            "first_close_object_in_tool_m": o.progress.and_then(|p| p.first_close_in_tool).map(|f| f.offset_m),
            "first_close_object_half_width_m": o.progress.and_then(|p| p.first_close_in_tool).map(|f| f.half_width_m),
            "aborted": o.aborted,
        })).collect::<Vec<_>>(),
    }))
}

/// Sums of trajectory errors over valid target points.
#[derive(Default)]
struct TrajErrors {
    all: (f64, usize),
    moving: (f64, usize),
    endpoint: (f64, usize),
    moving_endpoint: (f64, usize),
}

impl TrajErrors {
    fn add(&mut self, s: &Sample, p: &Prediction) {
        let Some(t) = &s.tracks else { return };
        let h = t.horizon;
        for (i, anchor) in p.anchors.iter().enumerate() {
            let Some(pred) = p.trajectories.get(i) else {
                continue;
            };
            let mut q = *anchor;
            let mut target = Vec::with_capacity(h);
            for k in 0..h {
                let d = t.increments[i * h + k];
                for c in 0..3 {
                    q[c] += d[c] as f64;
                }
                target.push(q);
            }
            let end = target[h - 1];
            let moving = ((end[0] - anchor[0]).powi(2)
                + (end[1] - anchor[1]).powi(2)
                + (end[2] - anchor[2]).powi(2))
            .sqrt()
                > MOVING_THRESHOLD_M;
            for k in 0..h {
                if t.mask[i * h + k] <= 0.0 {
                    continue;
                }
                let e = (0..3)
                    .map(|c| (pred[k][c] - target[k][c]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                self.all.0 += e;
                self.all.1 += 1;
                if moving {
                    self.moving.0 += e;
                    self.moving.1 += 1;
                }
                if k == h - 1 {
                    self.endpoint.0 += e;
                    self.endpoint.1 += 1;
                    if moving {
                        self.moving_endpoint.0 += e;
                        self.moving_endpoint.1 += 1;
                    }
                }
            }
        }
    }

    fn json(&self) -> Value {
        let cm = |(s, n): (f64, usize)| {
            if n == 0 {
                Value::Null
            } else {
                json!(100.0 * s / n as f64)
            }
        };
        json!({
            "mean_error_cm": cm(self.all),
            "endpoint_error_cm": cm(self.endpoint),
            "moving_mean_error_cm": cm(self.moving),
            "moving_endpoint_error_cm": cm(self.moving_endpoint),
            "points": self.all.1,
            "moving_points": self.moving.1,
        })
    }
}

fn eval_traj(a: &EvalDataArgs) -> Result<Value> {
    let policy = crate::policy_source::policy_or_builtin(a.policy.as_deref())?;
    let ckpt = policy.checkpoint();
    let cfg = &ckpt.config;
    if !cfg.ablation.uses_trajectory() {
        anyhow::bail!(
            "{}: the `{}` ablation predicts no trajectories",
            policy.dir().display(),
            cfg.ablation.name()
        );
    }
    let samples = samples_for(
        cfg,
        &a.data,
        a.frame_stride,
        TrackSource::Simulator,
        ActionSource::Follower,
        2,
    )?;
    let mut matched = TrajErrors::default();
    let mut mismatched = TrajErrors::default();
    let mut swapped_to = Vec::new();
    for (k, s) in samples.iter().enumerate() {
        let seed = a.seed + k as u64;
        let opts = StepOptions {
            display_trajectories: true,
        };
        let p = ckpt
            .model
            .step_with(&s.observation, seed, opts)
            .with_context(|| format!("{} frame {}", s.origin.episode, s.origin.frame))?;
        matched.add(s, &p);
        let other = match &a.mismatched {
            Some(i) => i.clone(),
            None => other_instruction(&s.observation.instruction),
        };
        let mut obs = s.observation.clone();
        obs.instruction = other.clone();
        let p = ckpt.model.step_with(&obs, seed, opts)?;
        mismatched.add(s, &p);
        if !swapped_to.contains(&other) {
            swapped_to.push(other);
        }
        eprint!("\rsample {}/{}", k + 1, samples.len());
    }
    eprintln!();
    Ok(json!({
        "policy": policy.dir().display().to_string(),
        "trained": policy.trained(),
        "samples": samples.len(),
        "horizon": cfg.trajectory.horizon,
        "moving_threshold_m": MOVING_THRESHOLD_M,
        "matched": matched.json(),
        "mismatched": mismatched.json(),
        "mismatched_instructions": swapped_to,
    }))
}

/// The instruction of the next simulated task whose instruction differs from `instruction`.
fn other_instruction(instruction: &str) -> String {
    let i = Task::ALL
        .iter()
        .position(|t| t.instruction() == instruction)
        .unwrap_or(0);
    (1..Task::ALL.len())
        .map(|k| Task::ALL[(i + k) % Task::ALL.len()].instruction())
        .find(|t| *t != instruction)
        .unwrap_or("do nothing")
        .to_string()
}

/// Per-episode mean errors summed with their step counts as weights.
#[derive(Default)]
struct StepWeighted {
    sum: ActionError,
    steps: usize,
}

impl StepWeighted {
    fn add(&mut self, e: Option<&ActionError>) {
        if let Some(e) = e {
            let w = e.steps as f64;
            self.sum.translation_m += e.translation_m * w;
            self.sum.rotation_deg += e.rotation_deg * w;
            self.sum.gripper += e.gripper * w;
            self.steps += e.steps;
        }
    }

    /// The step-weighted mean of one field (`null` without steps).
    fn mean(&self, field: impl Fn(&ActionError) -> f64) -> Value {
        if self.steps == 0 {
            Value::Null
        } else {
            json!(field(&self.sum) / self.steps as f64)
        }
    }
}

fn eval_actions(a: &EvalDataArgs) -> Result<Value> {
    let policy = crate::policy_source::policy_or_builtin(a.policy.as_deref())?;
    let episodes = session_episodes(&a.data)?;
    let mut per_episode = Vec::new();
    let (mut policy_sum, mut still_sum) = (StepWeighted::default(), StepWeighted::default());
    for path in &episodes {
        let source = EpisodeSource::open(path)?;
        let options = ReplayOptions {
            every: policy.horizon(),
            query_every: None,
            speed: None,
            seed: a.seed,
            cloud_stride: 64,
        };
        let summary = replay(&source, Some(&policy), None, &options, |_, _| {})?;
        let e = summary.mean_error();
        let still = summary.mean_holding_still_error();
        policy_sum.add(e.as_ref());
        still_sum.add(still.as_ref());
        eprintln!(
            "{}: {} (holding still: {})",
            path.display(),
            e.map_or("no queries".into(), |e| format!(
                "{:.1} mm, {:.1} deg, gripper {:.3}",
                e.translation_m * 1e3,
                e.rotation_deg,
                e.gripper
            )),
            still.map_or("-".into(), |e| format!("{:.1} mm", e.translation_m * 1e3))
        );
        per_episode.push(json!({
            "episode": path.display().to_string(),
            "queries": summary.queries.len(),
            "translation_mm": e.map(|e| e.translation_m * 1e3),
            "rotation_deg": e.map(|e| e.rotation_deg),
            "gripper": e.map(|e| e.gripper),
            "holding_still_translation_mm": still.map(|e| e.translation_m * 1e3),
        }));
    }
    Ok(json!({
        "policy": policy.dir().display().to_string(),
        "trained": policy.trained(),
        "episodes": episodes.len(),
        "translation_mm": policy_sum.mean(|e| e.translation_m * 1e3),
        "rotation_deg": policy_sum.mean(|e| e.rotation_deg),
        "gripper": policy_sum.mean(|e| e.gripper),
        "holding_still": {
            "translation_mm": still_sum.mean(|e| e.translation_m * 1e3),
            "rotation_deg": still_sum.mean(|e| e.rotation_deg),
            "gripper": still_sum.mean(|e| e.gripper),
        },
        "steps_compared": policy_sum.steps,
        "per_episode": per_episode,
    }))
}
