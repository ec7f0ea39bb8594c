//! `geomvla snapshot`: the debug view of one frame rendered headless to PNG (3D views from the
//! fixed virtual cameras and the camera panels).

use crate::frames::recorded::{EpisodeFrames, RunnerPolicy};
use crate::frames::sim::SimRollout;
use crate::frames::{Annotator, FrameSource, Query, compare_checkpoint};
use crate::jobs::Progress;
use anyhow::{Context, Result, bail};
use clap::Args;
use geomvla_recorder::sim::Task;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::render3d::write_snapshots;
use std::path::PathBuf;

/// `geomvla snapshot` arguments.
#[derive(Args, Debug)]
pub struct SnapshotArgs {
    /// The episode (`episode_NNNNNN.mcap`) to draw a step of.
    #[arg(required_unless_present = "sim")]
    pub episode: Option<PathBuf>,
    /// Instead of an episode: a simulated task whose scripted demonstration is the source
    /// (`geomvla sim tasks`).
    #[arg(long, conflicts_with = "episode")]
    pub sim: Option<String>,
    /// Layout seed of the simulated demonstration.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frame index: the episode step, or (with `--sim`) 10 frames per second of the
    /// demonstration.
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// A checkpoint directory: its prediction on the frame is drawn too.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Seed of the policy query.
    #[arg(long, default_value_t = 0)]
    pub policy_seed: u64,
    /// Chunks to sample with seeds `--policy-seed`, `+1`, …; the others are drawn beside the
    /// prediction (violet) to show its spread.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=32))]
    pub samples: u64,
    /// Ask the policy with this instruction as well and draw that prediction's
    /// trajectories and chunk (light blue) beside the frame's own.
    #[arg(long)]
    pub other_instruction: Option<String>,
    /// A second checkpoint directory whose prediction (same seed) is drawn beside the
    /// first's (orange).
    #[arg(long, requires = "policy")]
    pub second_policy: Option<PathBuf>,
    /// Station TOML (default: the built-in simulated ALOHA2 station).
    #[arg(long)]
    pub station: Option<PathBuf>,
}

/// Renders the snapshots; returns the files written, one per line.
pub fn run(args: &SnapshotArgs) -> Result<String> {
    // An episode brings its own station (its attachments); `--sim` uses `--station`.
    let (mut source, station): (Box<dyn FrameSource>, _) = match (&args.episode, &args.sim) {
        (Some(path), _) => {
            let episode = EpisodeSource::open(path)?;
            let station = episode.station().clone();
            (Box::new(EpisodeFrames(episode)), station)
        }
        (None, Some(sim)) => {
            let station = crate::station::load_station(args.station.as_deref())?;
            let rollout = SimRollout::run(
                &station,
                Task::from_name(sim)?,
                args.seed,
                &Progress::default(),
            );
            (Box::new(rollout), station)
        }
        (None, None) => bail!("give an episode file or --sim TASK"),
    };
    if args.frame >= source.len() {
        bail!(
            "--frame {}: {} has {} frames",
            args.frame,
            source.describe(),
            source.len()
        );
    }
    let mut frame = source
        .frame(args.frame)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("frame {} of {}", args.frame, source.describe()))?;
    if let Some(dir) = &args.policy {
        let mut policy = RunnerPolicy::load(dir, &station).map_err(anyhow::Error::msg)?;
        policy
            .annotate(
                &mut frame,
                &Query {
                    seed: args.policy_seed,
                    samples: args.samples as usize,
                    other_instruction: args.other_instruction.clone(),
                },
            )
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("querying {}", dir.display()))?;
    }
    if let Some(dir) = &args.second_policy {
        let mut second = RunnerPolicy::load(dir, &station).map_err(anyhow::Error::msg)?;
        let label = dir.display().to_string();
        compare_checkpoint(&mut second, &label, &mut frame, args.policy_seed)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("querying {}", dir.display()))?;
    }
    let files = write_snapshots(&frame, &args.out)?;
    Ok(files.iter().map(|f| format!("{}\n", f.display())).collect())
}
