//! `geomvla calib check` / `calib refine`: each camera's calibration against the station's
//! known geometry (the table and the posed follower) on a recorded episode — the depth
//! residual where they are rendered, per camera — and the mount that minimises it, written
//! into a copy of the station file.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use geomvla_recorder::calibration::refine::{Refinement, refine_camera};
use geomvla_recorder::calibration::{
    OCCLUSION_MM, RecordedFrame, Residuals, StationRenderer, check_frames, check_frames_each,
    overlay, recorded_frames, t_base_cam,
};
use geomvla_recorder::episode::EpisodeReader;
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_recorder::station::{CameraMount, StationConfig};
use geomvla_viewer::rerun_log::{SinkSpec, open_sink, paths};
use nalgebra::Isometry3;
use rerun::RecordingStream;
use rerun::blueprint::Blueprint;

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
        /// Also write `overlay_<camera>.png` here per camera: its middle frame's colour image
        /// with the rendered robot's outline (green), the table's (blue), and red where the
        /// measured depth is over 10 mm off the rendering.
        #[arg(long)]
        overlay: Option<PathBuf>,
        /// Also stream every checked frame's overlay and median residual to Rerun
        /// (`calibration/<camera>/overlay`, `…/depth_residual_mm` on the `time` timeline):
        /// `spawn`, `connect[=URL]`, `save=FILE.rrd`, `serve`.
        #[arg(long, value_name = "SINK")]
        rerun: Option<SinkSpec>,
    },
    /// Moves each camera's mount (`T_base_cam`, or a wrist camera's `T_ee_cam`) to where the
    /// rendered table and follower best match the measured depth over the episode's frames,
    /// prints the correction and the residual before and after, and writes the station file
    /// with the refined poses.
    Refine {
        /// A recorded `.mcap` episode (the arm moving over the scene helps).
        episode: PathBuf,
        /// The station calibration to start from (default: the one recorded in the episode).
        #[arg(long)]
        station: Option<PathBuf>,
        /// Only this camera (default: all).
        #[arg(long)]
        camera: Option<String>,
        /// Where to write the refined station TOML.
        #[arg(long)]
        out: PathBuf,
        /// Use every N-th frame of each camera.
        #[arg(long, default_value_t = 5)]
        frame_stride: usize,
        /// Cost evaluations per camera (each renders every frame used).
        #[arg(long, default_value_t = 1500)]
        max_evaluations: usize,
    },
}

/// Runs a calib command; returns the text to print.
pub fn run(command: CalibCommand) -> Result<String> {
    match command {
        CalibCommand::Check {
            episode,
            station,
            frame_stride,
            overlay,
            rerun,
        } => check(
            &episode,
            station.as_deref(),
            frame_stride,
            overlay.as_deref(),
            rerun.as_ref(),
        ),
        CalibCommand::Refine {
            episode,
            station,
            camera,
            out,
            frame_stride,
            max_evaluations,
        } => refine(
            &episode,
            station.as_deref(),
            camera.as_deref(),
            &out,
            frame_stride,
            max_evaluations,
        ),
    }
}

/// The episode's reader and the station to check, with a name for where it came from.
fn open(episode: &Path, station: Option<&Path>) -> Result<(EpisodeReader, StationConfig, String)> {
    let reader = EpisodeReader::open(episode)?;
    let (station, origin) = match station {
        Some(p) => (
            crate::station::load_station(Some(p))?,
            p.display().to_string(),
        ),
        None => (
            reader
                .station()
                .with_context(|| format!("{}: its recorded station", episode.display()))?,
            "the episode's own".to_string(),
        ),
    };
    Ok((reader, station, origin))
}

fn refine(
    episode: &Path,
    station: Option<&Path>,
    camera: Option<&str>,
    out_path: &Path,
    frame_stride: usize,
    max_evaluations: usize,
) -> Result<String> {
    let (reader, station, origin) = open(episode, station)?;
    let cameras: Vec<usize> = match camera {
        Some(name) => vec![
            station
                .cameras
                .iter()
                .position(|c| c.name == name)
                .with_context(|| {
                    let names: Vec<&str> =
                        station.cameras.iter().map(|c| c.name.as_str()).collect();
                    format!("--camera {name}: the station has {names:?}")
                })?,
        ],
        None => (0..station.cameras.len()).collect(),
    };
    let frames = recorded_frames(&reader, &station, frame_stride)?;
    let mut text = station.source_text.clone();
    let mut out = String::new();
    writeln!(
        out,
        "{}: refining from {origin} calibration, one frame in {frame_stride} per camera",
        episode.display()
    )?;
    for c in cameras {
        let started = std::time::Instant::now();
        let r = refine_camera(&station, &frames, c, max_evaluations)?;
        report(&mut out, &r, started.elapsed().as_secs_f64())?;
        let pose = match &r.mount {
            CameraMount::Base(t) => t,
            CameraMount::Wrist { t_ee_cam, .. } => t_ee_cam,
        };
        text = with_camera_pose(&text, c, pose)
            .with_context(|| format!("rewriting camera `{}` of {origin}", r.camera))?;
    }
    // The written file must load to the poses found.
    StationConfig::from_toml_str_with(&text, &out_path.display().to_string(), &|p| {
        geomvla_recorder::station::read_asset(p, out_path.parent())
    })
    .with_context(|| format!("{}: the refined station does not load", out_path.display()))?;
    std::fs::write(out_path, &text).with_context(|| format!("writing {}", out_path.display()))?;
    writeln!(out, "wrote {}", out_path.display())?;
    Ok(out)
}

fn report(out: &mut String, r: &Refinement, seconds: f64) -> Result<()> {
    let t = r.correction.translation.vector * 1000.0;
    let q = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    writeln!(
        out,
        "{}: moved ({:.1}, {:.1}, {:.1}) mm and {:.2}° in its own frame; residual median {} → {} \
         mm, p90 {} → {} mm; {} evaluations in {seconds:.1} s{}",
        r.camera,
        t.x,
        t.y,
        t.z,
        r.correction.rotation.angle().to_degrees(),
        q(r.before.quantile(0.5)),
        q(r.after.quantile(0.5)),
        q(r.before.quantile(0.9)),
        q(r.after.quantile(0.9)),
        r.evaluations,
        if r.converged {
            ""
        } else {
            " (budget spent before it came to rest)"
        }
    )?;
    if let Some(w) = r.weakest {
        writeln!(
            out,
            "  NOT PINNED DOWN: moving ({:.1}, {:.1}, {:.1}) mm / ({:.2}, {:.2}, {:.2})° barely \
             changes the residual; record the arm over more of the scene (for a wrist \
             camera: `geomvla record --leader sweep`)",
            w[0], w[1], w[2], w[3], w[4], w[5]
        )?;
    }
    Ok(())
}

/// `text` (a station TOML) with the `pose` of its `camera`-th `[[cameras]]` table replaced by
/// `{ xyz, rpy }` of `pose` (R = Rz·Ry·Rx, the station format's convention).
fn with_camera_pose(text: &str, camera: usize, pose: &Isometry3<f64>) -> Result<String> {
    let t = pose.translation.vector;
    let (roll, pitch, yaw) = pose.rotation.euler_angles();
    let line = format!(
        "pose = {{ xyz = [{:.6}, {:.6}, {:.6}], rpy = [{:.7}, {:.7}, {:.7}] }}",
        t.x, t.y, t.z, roll, pitch, yaw
    );
    let mut out = Vec::new();
    let (mut index, mut inside, mut done) = (None::<usize>, false, false);
    for l in text.lines() {
        let head = l.trim();
        if head.starts_with('[') {
            if head == "[[cameras]]" {
                index = Some(index.map_or(0, |i| i + 1));
                inside = index == Some(camera);
            } else {
                // `[cameras.depth_sensor]` and anything else ends the camera's own keys.
                inside = false;
            }
        }
        if inside && !done && head.starts_with("pose") && head[4..].trim_start().starts_with('=') {
            out.push(line.clone());
            done = true;
        } else {
            out.push(l.to_string());
        }
    }
    anyhow::ensure!(done, "no `pose = …` line in [[cameras]] table {camera}");
    Ok(out.join("\n") + "\n")
}

fn check(
    episode: &Path,
    station: Option<&Path>,
    frame_stride: usize,
    overlay_dir: Option<&Path>,
    rerun: Option<&SinkSpec>,
) -> Result<String> {
    let (reader, station, origin) = open(episode, station)?;
    let frames = recorded_frames(&reader, &station, frame_stride)?;
    let checks = match rerun {
        Some(spec) => {
            let opened = open_sink(spec, "calib-check", Blueprint::auto())?;
            let mut failed = None;
            let checks = check_frames_each(&station, &frames, |f, rendered| {
                if failed.is_none() {
                    failed = log_frame(&opened.rec, &station, f, rendered).err();
                }
            })?;
            if let Some(e) = failed {
                return Err(e).with_context(|| format!("streaming to Rerun ({spec})"));
            }
            opened.rec.flush_blocking()?;
            checks
        }
        None => check_frames(&station, &frames)?,
    };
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
    if let Some(dir) = overlay_dir {
        for path in write_overlays(&station, &frames, dir)? {
            writeln!(out, "wrote {}", path.display())?;
        }
    }
    Ok(out)
}

/// One checked frame to Rerun: its overlay and its median residual at its capture time.
fn log_frame(
    rec: &RecordingStream,
    station: &StationConfig,
    f: &RecordedFrame,
    rendered: &RgbdFrame,
) -> rerun::RecordingStreamResult<()> {
    let name = &station.cameras[f.camera].name;
    rec.set_duration_secs(paths::TIME_TIMELINE, f.stamp_ns as f64 / 1e9);
    rec.log(
        paths::calibration_overlay(name),
        &rerun::Image::from_rgb24(
            overlay(&f.color, rendered, &f.depth_mm),
            [rendered.width, rendered.height],
        ),
    )?;
    let mut residuals = Residuals::default();
    residuals.add(rendered, &f.depth_mm);
    if let Some(median) = residuals.quantile(0.5) {
        rec.log(
            paths::calibration_residual(name),
            &rerun::Scalars::single(median),
        )?;
    }
    Ok(())
}

/// `overlay_<camera>.png` in `dir` per camera: [`overlay`] of its middle frame in `frames`.
fn write_overlays(
    station: &StationConfig,
    frames: &[RecordedFrame],
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut renderer = StationRenderer::new(station)?;
    let mut written = Vec::new();
    for (c, cam) in station.cameras.iter().enumerate() {
        let own: Vec<_> = frames.iter().filter(|f| f.camera == c).collect();
        let Some(f) = own.get(own.len() / 2) else {
            continue;
        };
        let t = t_base_cam(station, c, &f.joints)?;
        let rendered = renderer.render(station, &f.joints, c, &t)?;
        let rgb = overlay(&f.color, &rendered, &f.depth_mm);
        let path = dir.join(format!("overlay_{}.png", cam.name));
        image::save_buffer(
            &path,
            &rgb,
            rendered.width,
            rendered.height,
            image::ColorType::Rgb8,
        )
        .with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}
