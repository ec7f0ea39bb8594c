//! `geomvla train`: the paper's two training stages on recorded sessions — `--stage traj`
//! (the 3D scene trajectory denoiser, motion-weighted flow loss) and `--stage policy --init
//! STAGE1` (action denoiser + trajectory denoiser + VLM, action loss only).
//!
//! This file sets a run up and starts it ([`run`]); beside it are the arguments (`args`), what
//! a new run starts from (`init`), how a run shares the machine's cores (`threads`) and the
//! training loop with its progress and Ctrl-C (`training_loop`).

mod args;
mod init;
mod threads;
mod training_loop;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use candle_core::Device;
use geomvla_model::train::{Stage, StatsUpdate, TRAINING_FILE, TrainOptions, Trainer, apply_stats};

use crate::train_data::{map_large_allocations, samples_for};
pub use args::{ActionsArg, StageArg, TracksArg, TrainArgs, TrajectoryArg, VlmArg};
use init::{new_run, track_source};
pub use threads::{op_threads, share_cores};
use training_loop::finish;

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
            Some(StageArg::Semantic) => Stage::Semantic,
            None => bail!("give --stage traj, policy or semantic (or --resume)"),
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
            let why = if stage != Stage::Policy {
                Some(format!("the `{}` stage does not train it", stage.name()))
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
        if stage == Stage::Semantic {
            let labelled = samples.iter().filter(|s| s.patch_labels.is_some()).count();
            if let Some(s) = samples.iter().find(|s| s.patch_labels.is_none()) {
                bail!(
                    "{} frame {}: no view has body-id images, which the semantic stage learns \
                     from (simulated episodes record them; {labelled} of {} samples have them)",
                    s.origin.episode,
                    s.origin.frame,
                    samples.len()
                );
            }
        } else {
            let which = match (stage, &args.init) {
                (Stage::Policy, Some(_)) => StatsUpdate::ActionOnly,
                _ => StatsUpdate::All,
            };
            let said = apply_stats(&mut cfg, &samples, which);
            writeln!(out, "statistics of the training split: {said}")?;
        }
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
            feature_noise: args.feature_noise,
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
