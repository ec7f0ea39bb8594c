//! `geomvla snapshot`: the debug view of one frame rendered headless to PNG (3D views from the
//! fixed virtual cameras and the camera panels).

use anyhow::{Context, Result, bail};
use clap::Args;
use geomvla_app::gui::jobs::Progress;
use geomvla_app::gui::policy::CheckpointPolicy;
use geomvla_app::gui::sim_source::SimRollout;
use geomvla_app::gui::source::{Annotator, FrameSource};
use geomvla_recorder::sim::Task;
use geomvla_viewer::render3d::write_snapshots;
use std::path::PathBuf;

/// `geomvla snapshot` arguments.
#[derive(Args, Debug)]
pub struct SnapshotArgs {
    /// Simulated task whose scripted demonstration is the source (`geomvla sim tasks`).
    #[arg(long)]
    pub sim: String,
    /// Layout seed of the simulated demonstration.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frame index (10 frames per second of the demonstration).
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
    /// Station TOML (default: the built-in simulated ALOHA2 station).
    #[arg(long)]
    pub station: Option<PathBuf>,
}

/// Renders the snapshots; returns the files written, one per line.
pub fn run(args: &SnapshotArgs) -> Result<String> {
    let station = crate::sim_cmd::load_station(args.station.as_deref())?;
    let task = Task::from_name(&args.sim)?;
    let mut source = SimRollout::run(&station, task, args.seed, &Progress::default());
    if args.frame >= source.len() {
        bail!(
            "--frame {}: the {} demonstration (seed {}) has {} frames",
            args.frame,
            task.name(),
            args.seed,
            source.len()
        );
    }
    let mut frame = source
        .frame(args.frame)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("frame {} of {}", args.frame, source.describe()))?;
    if let Some(dir) = &args.policy {
        let grippers = station.arms.iter().map(|a| a.gripper).collect();
        let mut policy = CheckpointPolicy::load(dir, grippers).map_err(anyhow::Error::msg)?;
        policy
            .annotate(&mut frame, args.policy_seed)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("querying {}", dir.display()))?;
    }
    let files = write_snapshots(&frame, &args.out)?;
    Ok(files.iter().map(|f| format!("{}\n", f.display())).collect())
}
