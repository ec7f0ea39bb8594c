//! What a new training run starts from: its configuration (a preset or the `--init`
//! checkpoint's, with the ablation and options of the command line), its initial weights and
//! the track source of its samples.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use geomvla_model::checkpoint::{self, WEIGHTS_FILE, random_weights};
use geomvla_model::config::{Ablation, GeomVlaConfig};
use geomvla_model::train::Stage;
use geomvla_viewer::training_samples::TrackSource;

use super::{TracksArg, TrainArgs};

pub(super) fn track_source(args: &TrainArgs, stage: Stage) -> Result<TrackSource> {
    if stage != Stage::Trajectory {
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
pub(super) enum InitWeights {
    /// Seeded random initialisation.
    Random(u64),
    /// A checkpoint's `model.safetensors`; with `Some(seed)`, the joint-angle denoiser
    /// (`--joint-angles`), the object tokens (`--privileged-objects`) and the context-position
    /// map (`--context-positions`) it lacks start from seeded random weights.
    File(PathBuf, Option<u64>),
}

impl InitWeights {
    pub(super) fn load(&self, cfg: &GeomVlaConfig) -> Result<HashMap<String, Tensor>> {
        Ok(match self {
            InitWeights::Random(seed) => random_weights(cfg, *seed, &Device::Cpu)?.1,
            InitWeights::File(w, new_modules) => {
                let mut t = candle_core::safetensors::load(w, &Device::Cpu)
                    .with_context(|| format!("{}: cannot read the weights", w.display()))?;
                if let Some(seed) = new_modules {
                    for (name, v) in random_weights(cfg, *seed, &Device::Cpu)?.1 {
                        let new_module = ["joint.", "objects.", "action.context_position."]
                            .iter()
                            .any(|m| name.starts_with(m));
                        if new_module {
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
pub(super) fn new_run(
    args: &TrainArgs,
    stage: Stage,
) -> Result<(GeomVlaConfig, InitWeights, bool)> {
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
            let new_positions = args.context_positions && !cfg.action.context_positions;
            cfg.action.context_positions |= args.context_positions;
            let new_objects = args.privileged_objects > 0 && cfg.privileged_objects == 0;
            if new_objects {
                cfg = cfg.with_privileged_objects(args.privileged_objects);
                cfg.action.context_positions |= args.context_positions;
            } else if args.privileged_objects > 0
                && args.privileged_objects != cfg.privileged_objects
            {
                bail!(
                    "{}: --init has {} privileged object slot(s), --privileged-objects asks for {}",
                    dir.join(checkpoint::CONFIG_FILE).display(),
                    cfg.privileged_objects,
                    args.privileged_objects
                );
            }
            if stage == Stage::Policy && !meta.trained && ablation.uses_trajectory() {
                eprintln!(
                    "note: --init {} is untrained; stage two normally starts from a stage-one run",
                    dir.display()
                );
            }
            Ok((
                cfg,
                InitWeights::File(
                    dir.join(WEIGHTS_FILE),
                    (new_joint || new_objects || new_positions).then_some(args.seed),
                ),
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
            cfg = cfg.with_privileged_objects(args.privileged_objects);
            cfg.action.context_positions |= args.context_positions;
            if stage == Stage::Policy && ablation.uses_trajectory() {
                eprintln!(
                    "note: stage two without --init: the trajectory denoiser starts from random weights"
                );
            }
            Ok((cfg, InitWeights::Random(args.seed), false))
        }
    }
}
