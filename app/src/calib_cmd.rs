//! `geomvla calib check`: each camera's calibration against the station's known geometry (the
//! table and the posed follower) on a recorded episode — the depth residual where they are
//! rendered, per camera.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use geomvla_recorder::calibration::{OCCLUSION_MM, check_episode};
use geomvla_recorder::episode::EpisodeReader;

/// `geomvla calib …`.
#[derive(Subcommand)]
pub enum CalibCommand {
    /// Renders the table and the follower at its recorded joints into every camera and prints
    /// the depth residual (measured − rendered) on their pixels: median and 90th percentile,
    /// mm. A calibrated camera stays within a few millimetres.
    Check {
        /// A recorded `.mcap` episode.
        episode: PathBuf,
        /// The station calibration to check (default: the one recorded in the episode); edit a
        /// copy and check again to see a correction's effect.
        #[arg(long)]
        station: Option<PathBuf>,
        /// Use every N-th frame of each camera.
        #[arg(long, default_value_t = 5)]
        frame_stride: usize,
    },
}

/// Runs a calib command; returns the text to print.
pub fn run(command: CalibCommand) -> Result<String> {
    match command {
        CalibCommand::Check {
            episode,
            station,
            frame_stride,
        } => check(&episode, station.as_deref(), frame_stride),
    }
}

fn check(episode: &Path, station: Option<&Path>, frame_stride: usize) -> Result<String> {
    let reader = EpisodeReader::open(episode)?;
    let (station, origin) = match station {
        Some(p) => (
            geomvla_app::sim_cmd::load_station(Some(p))?,
            p.display().to_string(),
        ),
        None => (
            reader
                .station()
                .with_context(|| format!("{}: its recorded station", episode.display()))?,
            "the episode's own".to_string(),
        ),
    };
    let checks = check_episode(&reader, &station, frame_stride)?;
    let mut out = String::new();
    writeln!(
        out,
        "{}: station `{}` ({origin} calibration), one frame in {frame_stride} per camera",
        episode.display(),
        station.name
    )?;
    writeln!(
        out,
        "camera     frames   pixels   median mm   p90 mm   occluded   no depth"
    )?;
    for c in &checks {
        let r = &c.residuals;
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
        writeln!(
            out,
            "{:10} {:6} {:8} {:>11} {:>8} {:>9.1}% {:>9.1}%",
            c.camera,
            c.frames,
            r.abs_mm.len(),
            fmt(c.median_mm()),
            fmt(c.p90_mm()),
            100.0 * r.occluded as f64 / (r.abs_mm.len() + r.occluded + r.no_depth).max(1) as f64,
            100.0 * r.no_depth as f64 / (r.abs_mm.len() + r.occluded + r.no_depth).max(1) as f64,
        )?;
    }
    writeln!(
        out,
        "(occluded: measured over {OCCLUSION_MM:.0} mm nearer than the table or robot, e.g. \
         objects on the table; a wrist camera sees the table, its fingers are too close for depth)"
    )?;
    Ok(out)
}
