//! `geomvla export lerobot`: recorded sessions as a LeRobot v3.0 dataset.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand, ValueEnum};
use geomvla_recorder::lerobot::{EpisodeSelection, ExportOptions, ExportProgress, export};

/// The formats `geomvla export` writes.
#[derive(Subcommand)]
pub enum ExportCommand {
    /// A LeRobot v3.0 dataset (parquet + H.264 MP4) that `lerobot` loads unchanged.
    Lerobot(LerobotArgs),
}

/// Which episodes to export.
#[derive(Clone, Copy, ValueEnum)]
pub enum Episodes {
    /// Those the session index marks successful.
    Successful,
    /// All of them.
    All,
}

/// `geomvla export lerobot`.
#[derive(Args)]
pub struct LerobotArgs {
    /// Session directories (each with `index.jsonl`).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// The dataset directory to create (built beside it and renamed when complete).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames per second of the dataset (default: the cameras' rate).
    #[arg(long)]
    pub fps: Option<u32>,
    /// Cameras to export, comma separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Option<Vec<String>>,
    /// Also export depth maps (uint16 millimetres, LeRobot depth-map image features).
    #[arg(long)]
    pub depth: bool,
    /// Which episodes.
    #[arg(long, value_enum, default_value = "successful")]
    pub episodes: Episodes,
    /// `robot_type` in `meta/info.json`.
    #[arg(long, default_value = "aloha")]
    pub robot_type: String,
    /// Add the episodes to the existing dataset at `--out`.
    #[arg(long)]
    pub append: bool,
}

/// Runs an export command; returns its report.
pub fn run(command: ExportCommand) -> Result<String> {
    let ExportCommand::Lerobot(a) = command;
    let options = ExportOptions {
        fps: a.fps,
        cameras: a.cameras,
        depth: a.depth,
        episodes: match a.episodes {
            Episodes::Successful => EpisodeSelection::Successful,
            Episodes::All => EpisodeSelection::All,
        },
        robot_type: a.robot_type,
        append: a.append,
    };
    let started = std::time::Instant::now();
    let mut progress = |p: &ExportProgress| {
        let eta = started.elapsed().as_secs_f64() / p.done as f64 * (p.total - p.done) as f64;
        eprint!(
            "\rexport {}/{} episodes  ETA {eta:.0} s   ",
            p.done, p.total
        );
        let _ = std::io::stderr().flush();
    };
    let r = export(&a.sessions, &a.out, &options, &mut progress)?;
    eprintln!();
    let mut s = format!(
        "LeRobot v3.0 dataset {}: {} episodes, {} frames ({} episodes and {} frames added)\n",
        r.out.display(),
        r.total_episodes,
        r.total_frames,
        r.episodes_added,
        r.frames_added
    );
    let mb = |b: u64| b as f64 / 1e6;
    s += &format!(
        "exported {:.1} s of recording in {:.1} s ({:.1}× real time, {:.0} frames/s); \
         dataset {:.1} MB, source MCAP {:.1} MB\n",
        r.recorded_s,
        r.elapsed_s,
        r.recorded_s / r.elapsed_s.max(1e-9),
        r.frames_added as f64 / r.elapsed_s.max(1e-9),
        mb(r.dataset_bytes),
        mb(r.source_bytes)
    );
    for (path, why) in &r.skipped {
        s += &format!("skipped {}: {why}\n", path.display());
    }
    Ok(s)
}
