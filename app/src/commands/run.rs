//! `geomvla run`: the policy in closed loop on the simulated station, streamed to Rerun.

use anyhow::{Context, Result, bail};
use clap::Args;
use geomvla_recorder::clock::{Clock, Pacing};
use geomvla_recorder::devices::dynamixel::{DynamixelArm, RigConfig};
use geomvla_recorder::devices::leader::keyboard::KeyboardSource;
use geomvla_recorder::devices::robot::ArmRobot;
use geomvla_recorder::sim::Task;
use geomvla_viewer::cloud::DEFAULT_CLOUD_STRIDE;
use geomvla_viewer::rerun_log::{
    DEFAULT_QUEUE, FrameLogOptions, Logger, SinkSpec, blueprint, open_sink,
};
use geomvla_viewer::runtime::closed_loop::{
    EpisodeOutcome, LiveFrames, LoopRobot, RunOptions, run_robot, run_sim,
};
use std::fmt::Write;
use std::path::PathBuf;

use crate::recording::RobotKind;

/// `geomvla run` arguments.
#[derive(Args, Debug)]
pub struct RunArgs {
    #[arg(long, value_enum, default_value = "sim")]
    pub robot: RobotKind,
    /// Task (`geomvla sim tasks`; on a real robot any name, with `--instruction`).
    #[arg(long)]
    pub task: String,
    /// Instruction given to the policy (default: the simulated task's).
    #[arg(long)]
    pub instruction: Option<String>,
    /// Dynamixel rig TOML (`--robot aloha`).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// A camera for a station camera: `NAME=DEVICE` (colour only) or
    /// `NAME=color:DEVICE,depth:DEVICE` (depth registered to colour with the station's
    /// `depth_sensor`); `--robot aloha`, repeatable.
    #[arg(long = "camera", value_name = "NAME=DEVICE")]
    pub cameras: Vec<String>,
    /// The oldest a camera frame may be when the policy is queried (`--robot aloha`; default:
    /// five camera periods, at least 200 ms); an older one holds the follower and ends the run.
    #[arg(long, value_name = "MS")]
    pub max_frame_age_ms: Option<u64>,
    /// Checkpoint directory (default: the built-in trained `sim` policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    pub episodes: usize,
    /// Layout seed of the first episode (episode k uses seed + k).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Give up an episode after this many control steps.
    #[arg(long, default_value_t = 1500)]
    pub max_steps: usize,
    /// Steps of each action chunk executed before the next query (default: all; one with
    /// `--temporal-ensemble`).
    #[arg(long)]
    pub execute: Option<usize>,
    /// Temporal ensembling (ACT): query every `--execute` steps and command the weighted
    /// mean of the overlapping chunks' predictions, the `i`-th oldest weighted `exp(−M·i)`.
    #[arg(long, value_name = "M", value_parser = crate::commands::eval::ensemble_decay)]
    pub temporal_ensemble: Option<f64>,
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
    let station = crate::station::load_station(args.station.as_deref())?;
    let sim_task = Task::from_name(&args.task);
    let instruction = match (&args.instruction, &sim_task) {
        (Some(i), _) => i.clone(),
        (None, Ok(t)) => t.instruction().to_string(),
        (None, Err(e)) => bail!("{e}; on a real robot give --instruction"),
    };
    let policy = crate::policy_source::policy_or_builtin(args.policy.as_deref())?;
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
        &format!("run-{}-seed{}", args.task, args.seed),
        blueprint(&cameras, &arms),
    )?;
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), DEFAULT_QUEUE);
    let options = RunOptions {
        episodes: args.episodes,
        seed: args.seed,
        max_steps: args.max_steps,
        execute: args.execute,
        ensemble: args.temporal_ensemble,
        cloud_stride: args.cloud_stride,
    };
    let report = |o: &EpisodeOutcome| {
        eprintln!(
            "episode {}: {} after {} steps ({} queries, {:.1} ms each){}{}{}",
            o.seed,
            if o.success { "success" } else { "failure" },
            o.steps,
            o.queries,
            o.mean_query_ms,
            if o.emergency_stop {
                " — EMERGENCY STOP"
            } else {
                ""
            },
            o.stop_action
                .as_ref()
                .map_or(String::new(), |a| format!(": {a}")),
            o.aborted
                .as_ref()
                .map_or(String::new(), |a| format!("; stopped: {a}"))
        );
    };
    let outcomes = match args.robot {
        RobotKind::Sim => {
            if !args.cameras.is_empty() || args.rig.is_some() {
                bail!("--camera and --rig are for --robot aloha");
            }
            run_sim(
                &station,
                sim_task?,
                &policy,
                Some(&logger),
                &options,
                report,
            )?
        }
        RobotKind::Aloha => {
            let rig_path = args
                .rig
                .as_ref()
                .context("--robot aloha needs --rig <rig.toml>")?;
            if !std::io::IsTerminal::is_terminal(&std::io::stdin()) {
                bail!("--robot aloha needs an interactive terminal: Q/Esc is the emergency stop");
            }
            let rig = RigConfig::load(rig_path)?;
            let cams = crate::camera_args::open(&args.cameras, &station, Clock::new())?;
            let mut frames = LiveFrames::start(&station, cams)?;
            if let Some(ms) = args.max_frame_age_ms {
                frames = frames.with_max_age(std::time::Duration::from_millis(ms));
            }
            let mut robot = ArmRobot::new(
                Box::new(DynamixelArm::connect(&rig.follower)?),
                rig.follower.limits(),
                Some(station.arms[0].follower.clone()),
            )?;
            let mut keys = KeyboardSource::terminal()?;
            eprintln!("keys: N next episode · S/F mark success/failure · Q/Esc EMERGENCY STOP");
            let mut r = LoopRobot {
                robot: &mut robot,
                frames: &mut frames,
                events: Some(&mut keys),
                pacing: Pacing::RealTime,
                station: &station,
            };
            run_robot(
                &mut r,
                &instruction,
                &policy,
                Some(&logger),
                &options,
                report,
            )?
        }
    };
    let stats = logger.finish()?;
    for o in &outcomes {
        writeln!(
            out,
            "episode seed {}: {} after {} steps, {} queries ({:.1} ms each, {} without a \
             view for lack of depth), {} IK misses{}",
            o.seed,
            if o.success { "success" } else { "failure" },
            o.steps,
            o.queries,
            o.mean_query_ms,
            o.views_dropped,
            o.ik_misses,
            o.aborted
                .as_ref()
                .map_or(String::new(), |a| format!("; stopped: {a}"))
        )?;
    }
    let ok = outcomes.iter().filter(|o| o.success).count();
    writeln!(out, "success: {ok}/{} on {}", outcomes.len(), args.task)?;
    writeln!(out, "rerun ({}): {}", args.rerun, stats.counts_text())?;
    Ok(out)
}
