//! `geomvla demo`: one scripted episode on the simulated station, headless, with camera frames
//! and a summary written to the output folder.

use crate::images::write_frame_pngs;
use anyhow::{Context, Result};
use geomvla_recorder::frame::RgbdFrame;
use geomvla_recorder::sim::{StationCameras, Task, camera_due, run_scripted};
use geomvla_recorder::station::StationConfig;
use serde_json::json;
use std::path::Path;
use std::time::{Duration, Instant};

/// Seconds of episode between two saved frame sets.
const SAVE_EVERY_S: f64 = 1.0;

/// Runs the demo and returns the text summary it also writes to `out/summary.txt`.
pub fn run(station: StationConfig, task: Task, seed: u64, out: &Path) -> Result<String> {
    let frames_dir = out.join("frames");
    std::fs::create_dir_all(&frames_dir)
        .with_context(|| format!("creating {}", frames_dir.display()))?;
    let (control_hz, camera_hz) = (station.control_hz, station.camera_hz);
    let save_every = (SAVE_EVERY_S * control_hz).round().max(1.0) as usize;
    let mut cams: Option<StationCameras> = None;
    let mut render_time = Duration::ZERO;
    let mut camera_frames = 0usize;
    let mut saved = 0usize;
    let mut frame = RgbdFrame::default();
    let mut error: Option<anyhow::Error> = None;
    let started = Instant::now();
    let outcome = run_scripted(&station, task, seed, 60 * control_hz as usize, |tick| {
        if error.is_some() || !camera_due(tick.step, control_hz, camera_hz) {
            return;
        }
        let result = (|| -> Result<()> {
            let cams = match &mut cams {
                Some(c) => c,
                None => cams.insert(StationCameras::new(tick.world)?),
            };
            let save = tick.step == 1 || tick.step % save_every == 0;
            for c in 0..tick.world.station.cameras.len() {
                let t = Instant::now();
                cams.render_into(tick.world, c, &mut frame)?;
                render_time += t.elapsed();
                camera_frames += 1;
                if save {
                    let stem = format!("{}_{:05}", frame.camera, tick.step);
                    write_frame_pngs(&frame, &frames_dir, &stem)?;
                    saved += 1;
                }
            }
            Ok(())
        })();
        if let Err(e) = result {
            error = Some(e);
        }
    });
    if let Some(e) = error {
        return Err(e);
    }
    let wall = started.elapsed().as_secs_f64();
    let sim_s = outcome.steps as f64 / control_hz;
    let render_ms = render_time.as_secs_f64() * 1e3 / camera_frames.max(1) as f64;
    let summary = json!({
        "task": task.name(),
        "instruction": task.instruction(),
        "seed": seed,
        "success": outcome.success,
        "expert_failure": outcome.expert_failure,
        "steps": outcome.steps,
        "control_hz": control_hz,
        "camera_hz": camera_hz,
        "episode_seconds": sim_s,
        "wall_seconds": wall,
        "camera_frames_rendered": camera_frames,
        "mean_ms_per_camera_frame": render_ms,
        "frames_saved": saved,
    });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )
    .with_context(|| format!("writing {}", out.join("summary.json").display()))?;
    let text = format!(
        "task: {} (seed {seed})\ninstruction: {}\nsuccess: {}\nsteps: {} ({sim_s:.1} s of episode at {control_hz} Hz)\n\
         cameras: {} frames rendered at {camera_hz} Hz, {render_ms:.2} ms per frame\n\
         wall time: {wall:.2} s ({:.1}x real time including PNG output)\nframes saved: {saved} PNG pairs in {}\n",
        task.name(),
        task.instruction(),
        if outcome.success { "yes" } else { "no" },
        outcome.steps,
        camera_frames,
        sim_s / wall.max(1e-9),
        frames_dir.display(),
    );
    std::fs::write(out.join("summary.txt"), &text)
        .with_context(|| format!("writing {}", out.join("summary.txt").display()))?;
    Ok(text)
}
