//! `geomvla run`: the policy in closed loop on the simulated station, streamed to Rerun.

use anyhow::{Result, bail};
use clap::Args;
use geomvla_recorder::sim::Task;
use geomvla_viewer::closed_loop::{RunOptions, run_sim};
use geomvla_viewer::policy_runner::PolicyRunner;
use geomvla_viewer::rerun_log::{
    DEFAULT_QUEUE, FrameLogOptions, Logger, SinkSpec, blueprint, open_sink,
};
use geomvla_viewer::scene::DEFAULT_CLOUD_STRIDE;
use std::fmt::Write;
use std::path::PathBuf;

use crate::record_cmd::RobotKind;

/// `geomvla run` arguments.
#[derive(Args, Debug)]
pub struct RunArgs {
    #[arg(long, value_enum, default_value = "sim")]
    pub robot: RobotKind,
    /// Task (`geomvla sim tasks`).
    #[arg(long)]
    pub task: String,
    /// Checkpoint directory.
    #[arg(long)]
    pub policy: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub episodes: usize,
    /// Layout seed of the first episode (episode k uses seed + k).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Give up an episode after this many control steps.
    #[arg(long, default_value_t = 1500)]
    pub max_steps: usize,
    /// Steps of each action chunk executed before the next query (default: all).
    #[arg(long)]
    pub execute: Option<usize>,
    /// Rerun sink: spawn, connect[=URL], save=FILE.rrd (or FILE.rrd), serve.
    #[arg(long, default_value = "spawn")]
    pub rerun: SinkSpec,
    /// Station TOML (default: the built-in simulated ALOHA2 station).
    #[arg(long)]
    pub station: Option<PathBuf>,
    /// Lift every n-th pixel (in x and y) into the logged point cloud.
    #[arg(long, default_value_t = DEFAULT_CLOUD_STRIDE)]
    pub cloud_stride: usize,
}

/// Runs `geomvla run`; returns the text to print.
pub fn run(args: RunArgs) -> Result<String> {
    if args.robot == RobotKind::Aloha {
        bail!(
            "--robot aloha: closed-loop runs on the real robot need RGB-D cameras, and the \
             recorder's real camera backend (V4L2) gives colour only; run on --robot sim"
        );
    }
    let station = crate::sim_cmd::load_station(args.station.as_deref())?;
    let task = Task::from_name(&args.task)?;
    let policy = PolicyRunner::load(&args.policy)?;
    let mut out = String::new();
    if !policy.trained() {
        writeln!(
            out,
            "note: {} holds UNTRAINED (random) weights: expect failures",
            policy.dir().display()
        )?;
    }
    let cameras: Vec<String> = station.cameras.iter().map(|c| c.name.clone()).collect();
    let arms: Vec<String> = station.arms.iter().map(|a| a.name.clone()).collect();
    let opened = open_sink(
        &args.rerun,
        &format!("run-{}-seed{}", task.name(), args.seed),
        blueprint(&cameras, &arms),
    )?;
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), DEFAULT_QUEUE);
    let options = RunOptions {
        episodes: args.episodes,
        seed: args.seed,
        max_steps: args.max_steps,
        execute: args.execute,
        cloud_stride: args.cloud_stride,
    };
    let outcomes = run_sim(&station, task, &policy, Some(&logger), &options, |o| {
        eprintln!(
            "seed {}: {} after {} steps ({} queries, {:.1} ms each)",
            o.seed,
            if o.success { "success" } else { "failure" },
            o.steps,
            o.queries,
            o.mean_query_ms
        );
    })?;
    let stats = logger.finish()?;
    for o in &outcomes {
        writeln!(
            out,
            "episode seed {}: {} after {} steps, {} queries ({:.1} ms each), {} IK misses{}",
            o.seed,
            if o.success { "success" } else { "failure" },
            o.steps,
            o.queries,
            o.mean_query_ms,
            o.ik_misses,
            o.aborted
                .as_ref()
                .map_or(String::new(), |a| format!("; stopped: {a}"))
        )?;
    }
    let ok = outcomes.iter().filter(|o| o.success).count();
    writeln!(out, "success: {ok}/{} on {}", outcomes.len(), task.name())?;
    writeln!(
        out,
        "rerun ({}): {} frames logged, {} dropped",
        args.rerun, stats.logged, stats.dropped
    )?;
    Ok(out)
}
