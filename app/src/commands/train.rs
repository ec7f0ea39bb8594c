//! `geomvla train`: the paper's two training stages on recorded sessions — `--stage traj`
//! (the 3D scene trajectory denoiser, motion-weighted flow loss) and `--stage policy --init
//! STAGE1` (action denoiser + trajectory denoiser + VLM, action loss only).

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use clap::{Args, ValueEnum};
use geomvla_model::checkpoint::{self, WEIGHTS_FILE, random_weights};
use geomvla_model::config::{Ablation, GeomVlaConfig};
use geomvla_model::train::{
    Sample, Stage, StatsUpdate, StepReport, TRAINING_FILE, TrainOptions, Trainer, apply_stats,
};
use geomvla_viewer::training_samples::{ActionSource, TrackSource};

use crate::train_data::{map_large_allocations, samples_for};

/// `--stage`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum StageArg {
    /// Stage one: the trajectory denoiser.
    Traj,
    /// Stage two: the whole policy with the action loss.
    Policy,
}

/// `--vlm`: what happens to Florence-2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum VlmArg {
    /// Frozen in stage one when it holds pretrained weights (the paper), trained otherwise.
    Auto,
    /// Never updated.
    Frozen,
    /// Always updated.
    Trained,
}

/// `--trajectory`: what stage two does with stage one's trajectory denoiser.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TrajectoryArg {
    /// Trained on with the action loss (the paper).
    Trained,
    /// Kept as stage one left it; with `--vlm frozen` each sample's motion stage is computed
    /// once (about the without-motion ablation's speed).
    Frozen,
}

/// `--tracks`: where stage one's target tracks come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TracksArg {
    /// Exact tracks from the simulator's recorded body poses and body-id images.
    Sim,
    /// SpatialTrackerV2 `.npz` pseudo-labels under `--tracks-dir`.
    Spatialtracker,
}

/// `--actions`: which joints the demonstrated action chunk is read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ActionsArg {
    /// The follower's measured joints at the next steps (what it did).
    Follower,
    /// The leader's joints from this step on, through the teleop mapping (what the follower
    /// was told; the ALOHA/ACT convention, and the expert's own path with `--expert-noise`).
    Leader,
}

impl From<ActionsArg> for ActionSource {
    fn from(a: ActionsArg) -> Self {
        match a {
            ActionsArg::Follower => ActionSource::Follower,
            ActionsArg::Leader => ActionSource::Leader,
        }
    }
}

/// `geomvla train` arguments.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// `traj` (stage one) or `policy` (stage two).
    #[arg(long, value_enum)]
    pub stage: Option<StageArg>,
    /// Session directories (or episode files) to train on (repeatable).
    #[arg(long = "data", value_name = "DIR")]
    pub data: Vec<PathBuf>,
    /// Checkpoint directory to write (and, with `--resume`, to continue).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run saved in `--out` exactly where it stopped.
    #[arg(long)]
    pub resume: bool,
    /// Preset of a new run (default `sim`; with `--init`, it must match the checkpoint's).
    #[arg(long)]
    pub preset: Option<String>,
    /// Start from this checkpoint's weights and configuration (stage two: the stage-one run).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Ablation variant of a new run (`full`, `without_motion`, …).
    #[arg(long, default_value = "full")]
    pub ablation: String,
    /// GeomVLA-JA: add the joint-angle denoiser (seeded new weights when `--init` has none)
    /// and train it on the demonstrated joints with the action loss.
    #[arg(long)]
    pub joint_angles: bool,
    /// New runs: Florence-2's last stage at twice the resolution, a patch grid of twice the
    /// preset's per side (the `sim` preset: 24×24 instead of 12×12, a 640×480 view's scene
    /// tokens 27×20 px instead of 53×40).
    #[arg(long)]
    pub fine_patches: bool,
    /// Optimiser steps of the run.
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// Micro-batches per optimiser step.
    #[arg(long, default_value_t = 1)]
    pub grad_accum: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Warm-up steps.
    #[arg(long, default_value_t = 50)]
    pub warmup: usize,
    /// Final learning rate as a fraction of `--lr`.
    #[arg(long, default_value_t = 0.1)]
    pub lr_floor: f64,
    /// Stage two: Gaussian noise (metres, per axis) on each sample's proprioceptive
    /// end-effector position, drawn afresh every step; the chunk's target poses stay as
    /// recorded, so the policy learns to steer back to the demonstration
    #[arg(long, default_value_t = 0.0)]
    pub proprio_noise: f64,
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f64,
    /// Global gradient-norm bound (0: off).
    #[arg(long, default_value_t = 1.0)]
    pub clip_norm: f64,
    /// Seed of the initial weights, batch order and flow noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Save every this many steps (and on Ctrl-C and at the end).
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// What happens to Florence-2.
    #[arg(long, value_enum, default_value = "auto")]
    pub vlm: VlmArg,
    /// With Florence-2 trained: keep DaViT's first K stages fixed, their output computed once
    /// per image, and train the later stages, the projector and the encoder.
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub vlm_frozen_stages: usize,
    /// Stage two: what happens to stage one's trajectory denoiser.
    #[arg(long, value_enum, default_value = "trained")]
    pub trajectory: TrajectoryArg,
    /// One sample every N front-camera frames.
    #[arg(long, default_value_t = 3)]
    pub frame_stride: usize,
    /// Where the demonstrated action chunks come from (give the same with `--resume`).
    #[arg(long, value_enum, default_value = "follower")]
    pub actions: ActionsArg,
    /// Track source of stage one.
    #[arg(long, value_enum, default_value = "sim")]
    pub tracks: TracksArg,
    /// Folder of SpatialTrackerV2 pseudo-labels (`--tracks spatialtracker`).
    #[arg(long)]
    pub tracks_dir: Option<PathBuf>,
    /// Threads decoding episodes.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Samples of a step computed at once, one thread each (default: the machine's cores).
    /// Changes only the speed: the weights after each step are the same for any value.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Stream the metrics to Rerun: spawn, connect[=URL], save=FILE.rrd, serve.
    #[arg(long)]
    pub rerun: Option<geomvla_viewer::rerun_log::SinkSpec>,
    /// Extra provenance saved with the checkpoint, `KEY=VALUE` (e.g. how the data was
    /// recorded; repeatable).
    #[arg(long = "provenance", value_name = "KEY=VALUE")]
    pub provenance: Vec<String>,
}

/// The commit of the working tree the command runs in, if it is a git checkout.
fn git_commit() -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// The machine's cores (1 when unknown).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Training workers of a run: `--workers`, else one per core; never more than the samples
/// of a step (known here only for a new run: `--resume` keeps the recorded batch).
fn workers(args: &TrainArgs) -> usize {
    let w = args.workers.unwrap_or_else(cores).max(1);
    if args.resume {
        w
    } else {
        w.min((args.batch_size * args.grad_accum).max(1))
    }
}

/// Threads each candle CPU op may use when `workers` training workers share `cores`: the
/// cores divided among the workers, at least one.
pub fn op_threads(cores: usize, workers: usize) -> usize {
    (cores / workers.max(1)).max(1)
}

/// Sizes candle's CPU thread pool for the run's workers, unless `CANDLE_NUM_THREADS` is set.
/// The pool is one per process and serves one op at a time: with two workers on two cores,
/// each op's threads spun while the other worker's op waited for the pool, and the `sim`
/// preset trained at 2.8 samples/s (full GeomVLA) against 5.9 with one thread per op.
///
/// Call it before any candle op and before the process starts a second thread (candle reads
/// the variable once, when its pool is first used).
pub fn share_cores(args: &TrainArgs) {
    if std::env::var_os("CANDLE_NUM_THREADS").is_some() {
        return;
    }
    let n = op_threads(cores(), workers(args));
    // SAFETY: called from `main` before any other thread exists, so nothing reads the
    // environment concurrently.
    unsafe { std::env::set_var("CANDLE_NUM_THREADS", n.to_string()) };
}

/// Raised by SIGINT: the loop saves and stops after the current step.
static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_sigint() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGINT,
            on_sigint as extern "C" fn(libc::c_int) as libc::sighandler_t,
        );
    }
}

fn track_source(args: &TrainArgs, stage: Stage) -> Result<TrackSource> {
    if stage == Stage::Policy {
        return Ok(TrackSource::None);
    }
    Ok(match args.tracks {
        TracksArg::Sim => TrackSource::Simulator,
        TracksArg::Spatialtracker => TrackSource::SpatialTracker {
            dir: args
                .tracks_dir
                .clone()
                .context("--tracks spatialtracker needs --tracks-dir DIR")?,
        },
    })
}

/// Where a new run's weights come from (read once the data has loaded: bad data fails
/// before a large model is built).
enum InitWeights {
    /// Seeded random initialisation.
    Random(u64),
    /// A checkpoint's `model.safetensors`; with `Some(seed)`, the joint-angle denoiser it
    /// lacks (`--joint-angles`) starts from seeded random weights.
    File(PathBuf, Option<u64>),
}

impl InitWeights {
    fn load(&self, cfg: &GeomVlaConfig) -> Result<HashMap<String, Tensor>> {
        Ok(match self {
            InitWeights::Random(seed) => random_weights(cfg, *seed, &Device::Cpu)?.1,
            InitWeights::File(w, new_joint) => {
                let mut t = candle_core::safetensors::load(w, &Device::Cpu)
                    .with_context(|| format!("{}: cannot read the weights", w.display()))?;
                if let Some(seed) = new_joint {
                    for (name, v) in random_weights(cfg, *seed, &Device::Cpu)?.1 {
                        if name.starts_with("joint.") {
                            t.entry(name).or_insert(v);
                        }
                    }
                }
                t
            }
        })
    }
}

/// The configuration and initial weights of a new run.
fn new_run(args: &TrainArgs, stage: Stage) -> Result<(GeomVlaConfig, InitWeights, bool)> {
    let ablation = Ablation::from_name(&args.ablation)?;
    match &args.init {
        Some(dir) => {
            let meta = checkpoint::read_config(dir)?;
            if let Some(p) = &args.preset
                && p != &meta.model.preset
            {
                bail!(
                    "{}: --init is a `{}` checkpoint, --preset asks for `{p}`",
                    dir.join(checkpoint::CONFIG_FILE).display(),
                    meta.model.preset
                );
            }
            if ablation.uses_trajectory() && !meta.model.ablation.uses_trajectory() {
                bail!(
                    "{}: --init is a `{}` checkpoint, which has no trajectory denoiser for \
                     --ablation {}; give --ablation {} to continue it",
                    dir.join(checkpoint::CONFIG_FILE).display(),
                    meta.model.ablation.name(),
                    ablation.name(),
                    meta.model.ablation.name()
                );
            }
            if args.fine_patches {
                bail!(
                    "--fine-patches builds a new model; the --init checkpoint {} keeps its own \
                     patch grid",
                    dir.display()
                );
            }
            let mut cfg = meta.model.with_ablation(ablation);
            let new_joint = args.joint_angles && cfg.joint.is_none();
            if new_joint {
                cfg = cfg.with_joint_angles();
            }
            if stage == Stage::Policy && !meta.trained && ablation.uses_trajectory() {
                eprintln!(
                    "note: --init {} is untrained; stage two normally starts from a stage-one run",
                    dir.display()
                );
            }
            Ok((
                cfg,
                InitWeights::File(dir.join(WEIGHTS_FILE), new_joint.then_some(args.seed)),
                meta.pretrained_vlm,
            ))
        }
        None => {
            let mut cfg = GeomVlaConfig::preset(args.preset.as_deref().unwrap_or("sim"))?
                .with_ablation(ablation);
            if args.joint_angles {
                cfg = cfg.with_joint_angles();
            }
            if args.fine_patches {
                cfg.florence2 = cfg.florence2.with_fine_last_stage();
            }
            if stage == Stage::Policy && ablation.uses_trajectory() {
                eprintln!(
                    "note: stage two without --init: the trajectory denoiser starts from random weights"
                );
            }
            Ok((cfg, InitWeights::Random(args.seed), false))
        }
    }
}

/// Runs `geomvla train`; returns the text to print.
pub fn run(args: TrainArgs) -> Result<String> {
    map_large_allocations();
    let device = Device::Cpu;
    let mut out = String::new();
    let started = Instant::now();
    let (trainer, data, provenance) = if args.resume {
        let (trainer, record) = Trainer::resume(&args.out, &device)?;
        let data: Vec<PathBuf> = if args.data.is_empty() {
            record
                .provenance
                .get("data")
                .map(|d| d.split('\n').map(PathBuf::from).collect())
                .unwrap_or_default()
        } else {
            args.data.clone()
        };
        writeln!(
            out,
            "resuming {} at step {}/{}",
            args.out.display(),
            record.step,
            record.options.steps
        )?;
        (trainer, data, record.provenance)
    } else {
        let stage = match args.stage {
            Some(StageArg::Traj) => Stage::Trajectory,
            Some(StageArg::Policy) => Stage::Policy,
            None => bail!("give --stage traj or --stage policy (or --resume)"),
        };
        if args.out.join(TRAINING_FILE).exists() {
            bail!(
                "{} already holds a training run: --resume it, or choose another --out",
                args.out.display()
            );
        }
        let (mut cfg, weights, pretrained_vlm) = new_run(&args, stage)?;
        if stage == Stage::Trajectory && !cfg.ablation.uses_trajectory() {
            bail!(
                "the `without_motion` ablation has no trajectory denoiser: train it with --stage policy"
            );
        }
        let frozen_trajectory = args.trajectory == TrajectoryArg::Frozen;
        if frozen_trajectory {
            let why = if stage == Stage::Trajectory {
                Some("stage one trains it".to_string())
            } else if !cfg.ablation.uses_trajectory() {
                Some(format!("the `{}` ablation has none", cfg.ablation.name()))
            } else if args.init.is_none() {
                Some("give --init with a stage-one run to keep".to_string())
            } else {
                None
            };
            if let Some(why) = why {
                bail!(
                    "--trajectory frozen keeps stage one's trajectory denoiser in stage two: {why}"
                );
            }
        }
        let freeze_vlm = match args.vlm {
            VlmArg::Frozen => true,
            VlmArg::Trained => false,
            VlmArg::Auto => stage == Stage::Trajectory && pretrained_vlm,
        };
        let tracks = track_source(&args, stage)?;
        let samples = samples_for(
            &cfg,
            &args.data,
            args.frame_stride,
            tracks,
            args.actions.into(),
            args.threads,
        )?;
        let which = match (stage, &args.init) {
            (Stage::Policy, Some(_)) => StatsUpdate::ActionOnly,
            _ => StatsUpdate::All,
        };
        let said = apply_stats(&mut cfg, &samples, which);
        writeln!(out, "statistics of the training split: {said}")?;
        let options = TrainOptions {
            stage,
            steps: args.steps,
            batch_size: args.batch_size,
            grad_accum: args.grad_accum,
            lr: args.lr,
            warmup: args.warmup,
            lr_floor: args.lr_floor,
            weight_decay: args.weight_decay,
            clip_norm: args.clip_norm,
            seed: args.seed,
            checkpoint_every: args.checkpoint_every,
            freeze_vlm,
            proprio_noise_m: args.proprio_noise,
            frozen_vision_stages: args.vlm_frozen_stages,
            frozen_trajectory,
        };
        let weights = weights.load(&cfg)?;
        let trainer = Trainer::new(cfg, &weights, options, pretrained_vlm, &device)?;
        let mut provenance = BTreeMap::new();
        provenance.insert(
            "command".into(),
            std::env::args().collect::<Vec<_>>().join(" "),
        );
        provenance.insert(
            "data".into(),
            args.data
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join("\n"),
        );
        if let Some(init) = &args.init {
            provenance.insert("init".into(), init.display().to_string());
        }
        provenance.insert("version".into(), env!("CARGO_PKG_VERSION").into());
        if let Some(c) = git_commit() {
            provenance.insert("commit".into(), c);
        }
        for kv in &args.provenance {
            let (k, v) = kv
                .split_once('=')
                .with_context(|| format!("--provenance `{kv}`: expected KEY=VALUE"))?;
            provenance.insert(k.to_string(), v.to_string());
        }
        // Kept until this run saves: the samples are loaded once.
        return finish(trainer, samples, provenance, args, out, started);
    };
    let cfg = trainer.config().clone();
    let tracks = track_source(&args, trainer.options().stage)?;
    let samples = samples_for(
        &cfg,
        &data,
        args.frame_stride,
        tracks,
        args.actions.into(),
        args.threads,
    )?;
    finish(trainer, samples, provenance, args, out, started)
}

fn finish(
    trainer: Trainer,
    samples: Vec<Sample>,
    provenance: BTreeMap<String, String>,
    args: TrainArgs,
    mut out: String,
    started: Instant,
) -> Result<String> {
    let workers = workers(&args);
    // The workers cover the cores: each product runs on its worker's thread.
    geomvla_model::layers::blas::set_threads(1);
    let mut trainer = trainer.with_workers(workers);
    let o = trainer.options().clone();
    let cfg = trainer.config();
    let episodes: std::collections::BTreeSet<&str> =
        samples.iter().map(|s| s.origin.episode.as_str()).collect();
    writeln!(
        out,
        "stage {}: `{}` ({}), {} samples from {} episodes loaded in {:.1} s; {} trainable parameters",
        o.stage.name(),
        cfg.preset,
        cfg.ablation.name(),
        samples.len(),
        episodes.len(),
        started.elapsed().as_secs_f64(),
        trainer.trainable_parameters()
    )?;
    let vlm = if o.freeze_vlm {
        "Florence-2 frozen"
    } else if trainer.pretrained_vlm() {
        "Florence-2 (pretrained) trained"
    } else {
        "Florence-2 holds RANDOM weights (no pretrained Florence-2 here): it is trained from scratch"
    };
    writeln!(out, "{vlm}")?;
    if o.frozen_trajectory {
        let cached = if o.freeze_vlm {
            ", its motion stage kept per sample"
        } else {
            ""
        };
        writeln!(
            out,
            "trajectory denoiser frozen as stage one left it{cached}; the motion fusion and \
             action denoiser train"
        )?;
    }
    if !o.freeze_vlm && o.frozen_vision_stages > 0 {
        writeln!(
            out,
            "DaViT stages 0..{} fixed (their output kept per image); the later stages, \
             projector and encoder train",
            o.frozen_vision_stages
        )?;
    }
    writeln!(
        out,
        "{workers} worker thread(s) per step, {} thread(s) per op",
        candle_core::utils::barrier_pool().n_workers() + 1
    )?;
    eprint!("{out}");
    install_sigint();
    let rerun = match &args.rerun {
        Some(spec) => Some(
            geomvla_viewer::rerun_log::open_sink(
                spec,
                &format!("train-{}", o.stage.name()),
                rerun::blueprint::Blueprint::auto(),
            )?
            .rec,
        ),
        None => None,
    };
    let t0 = Instant::now();
    let first = trainer.step();
    let total = o.steps;
    let last = trainer.run(&samples, &args.out, &provenance, &STOP, |r: &StepReport| {
        let done = r.step - first;
        let per_step = t0.elapsed().as_secs_f64() / done.max(1) as f64;
        let eta = per_step * (total - r.step) as f64;
        eprint!(
            "\rstep {}/{total}  loss {:.4} (flow {:.4}, bce {:.4})  lr {:.2e}  |g| {:.2}  {:.2} samples/s  ETA {:.0} s   ",
            r.step, r.loss, r.flow, r.bce, r.lr, r.grad_norm, r.samples_per_s, eta
        );
        let _ = std::io::stderr().flush();
        if let Some(rec) = &rerun {
            rec.set_time_sequence("step", r.step as i64);
            for (name, v) in [
                ("train/loss", r.loss),
                ("train/flow", r.flow),
                ("train/bce", r.bce),
                ("train/joint", r.joint),
                ("train/lr", r.lr),
                ("train/grad_norm", r.grad_norm),
                ("train/samples_per_s", r.samples_per_s),
            ] {
                let _ = rec.log(name, &rerun::Scalars::single(v));
            }
        }
    })?;
    eprintln!();
    let mut text = String::new();
    if STOP.load(Ordering::SeqCst) {
        writeln!(
            text,
            "stopped by Ctrl-C at step {}: saved; continue with --resume",
            trainer.step()
        )?;
    }
    if let Some(r) = last {
        let t = r.times;
        writeln!(
            text,
            "step {}/{}: loss {:.4} (flow {:.4}, bce {:.4}); last step {:.2} samples/s — data {:.0} ms, forward {:.0} ms, backward {:.0} ms, optimizer {:.0} ms",
            r.step,
            total,
            r.loss,
            r.flow,
            r.bce,
            r.samples_per_s,
            t.data_ms,
            t.forward_ms,
            t.backward_ms,
            t.optimizer_ms
        )?;
    }
    writeln!(
        text,
        "checkpoint: {} ({} steps in {:.1} min); metrics: {}",
        args.out.display(),
        trainer.step(),
        t0.elapsed().as_secs_f64() / 60.0,
        args.out.join(geomvla_model::train::METRICS_FILE).display()
    )?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::op_threads;

    #[test]
    fn workers_share_the_cores_among_their_ops() {
        assert_eq!(op_threads(2, 2), 1);
        assert_eq!(op_threads(2, 1), 2);
        assert_eq!(op_threads(16, 4), 4);
        assert_eq!(op_threads(16, 3), 5);
        // More workers than cores (or an unknown count) still leaves each op a thread.
        assert_eq!(op_threads(2, 8), 1);
        assert_eq!(op_threads(1, 0), 1);
    }
}
