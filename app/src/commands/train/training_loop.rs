//! The training loop of a loaded run: what it prints before it starts, the per-step progress
//! line and Rerun metrics, Ctrl-C (save and stop after the current step) and the closing
//! summary.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Result;
use geomvla_model::train::{Sample, Stage, StepReport, Trainer};

use super::TrainArgs;
use super::threads::workers;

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

pub(super) fn finish(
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
            "\rstep {}/{total}  loss {:.4}{}  lr {:.2e}  |g| {:.2}  {:.2} samples/s  ETA {:.0} s   ",
            r.step,
            r.loss,
            loss_terms(o.stage, r),
            r.lr,
            r.grad_norm,
            r.samples_per_s,
            eta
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
            "step {}/{}: loss {:.4}{}; last step {:.2} samples/s — data {:.0} ms, forward {:.0} ms, backward {:.0} ms, optimizer {:.0} ms",
            r.step,
            total,
            r.loss,
            loss_terms(o.stage, &r),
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

/// The loss terms a progress line shows: the semantic stage's cross-entropy and geometry
/// loss, or the flow loss and gripper BCE.
fn loss_terms(stage: Stage, r: &StepReport) -> String {
    match stage {
        Stage::Semantic => format!(" (cross-entropy {:.4}, geometry {:.4})", r.flow, r.bce),
        _ => format!(" (flow {:.4}, bce {:.4})", r.flow, r.bce),
    }
}
