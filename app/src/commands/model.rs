//! `geomvla model info` / `geomvla model init`: presets, parameter counts, checkpoints.

use anyhow::{Context, Result};
use geomvla_model::checkpoint;
use geomvla_model::config::{GeomVlaConfig, PRESETS};
use geomvla_model::policy::parameter_counts;
use std::fmt::Write;
use std::path::Path;

/// A description of a preset or checkpoint configuration with parameters per module.
pub fn info(cfg: &GeomVlaConfig, trained: Option<bool>) -> Result<String> {
    let mut s = String::new();
    writeln!(
        s,
        "preset: {} (ablation: {})",
        cfg.preset,
        cfg.ablation.name()
    )?;
    if let Some(trained) = trained {
        writeln!(
            s,
            "weights: {}",
            if trained {
                "trained"
            } else {
                "UNTRAINED (random initialisation)"
            }
        )?;
    }
    writeln!(s, "views: {}", cfg.views.join(", "))?;
    writeln!(
        s,
        "Florence-2: {} px, {}×{} patches, hidden {}",
        cfg.florence2.image_size(),
        cfg.florence2.patch_grid(),
        cfg.florence2.patch_grid(),
        cfg.florence2.hidden_size()
    )?;
    writeln!(
        s,
        "trajectory denoiser: hidden {}, {} encoder / {} decoder layers, {} heads, {} anchors × {} steps",
        cfg.trajectory.hidden_dim,
        cfg.trajectory.encoder_layers,
        cfg.trajectory.decoder_layers,
        cfg.trajectory.heads,
        cfg.trajectory.num_anchors(),
        cfg.trajectory.horizon
    )?;
    let counts = parameter_counts(cfg)?;
    let total: usize = counts.iter().map(|(_, n)| n).sum();
    writeln!(s, "parameters:")?;
    for (module, n) in &counts {
        writeln!(
            s,
            "  {module:<12} {n:>13}  ({:5.1} %)",
            100.0 * *n as f64 / total.max(1) as f64
        )?;
    }
    writeln!(s, "  {:<12} {total:>13}", "total")?;
    Ok(s)
}

/// The configuration of `--preset` or of a checkpoint directory.
pub fn load_config(
    preset: Option<&str>,
    checkpoint_dir: Option<&Path>,
) -> Result<(GeomVlaConfig, Option<bool>)> {
    match (preset, checkpoint_dir) {
        (_, Some(dir)) => {
            let c = checkpoint::read_config(dir)?;
            Ok((c.model, Some(c.trained)))
        }
        (Some(p), None) => Ok((GeomVlaConfig::preset(p)?, None)),
        (None, None) => anyhow::bail!("give --preset ({}) or --checkpoint DIR", PRESETS.join(", ")),
    }
}

/// Writes a randomly initialised checkpoint (optionally with real Florence-2 weights).
pub fn init(
    preset: &str,
    seed: u64,
    out: &Path,
    florence2: Option<&Path>,
    tokenizer: Option<&Path>,
) -> Result<String> {
    let cfg = GeomVlaConfig::preset(preset)?;
    match florence2 {
        Some(weights) => checkpoint::init_with_florence2(&cfg, seed, weights, tokenizer, out)?,
        None => checkpoint::init_random_config(&cfg, seed, out)?,
    }
    let what = if florence2.is_some() {
        "Florence-2 encoder from the given weights, other modules seeded random"
    } else {
        "all weights seeded random"
    };
    Ok(format!(
        "wrote an UNTRAINED `{preset}` checkpoint ({what}, seed {seed}) to {}\n",
        out.canonicalize()
            .with_context(|| format!("reading back {}", out.display()))?
            .display()
    ))
}
