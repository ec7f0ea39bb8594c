//! `geomvla demo`: records a scripted episode on the simulated station (a layout the built-in
//! policy never saw in training), replays it through the built-in trained GeomVLA (or, with
//! `--untrained`, a tiny random-initialised one) into an `.rrd`, renders headless snapshots of
//! the debug view, runs the policy in closed loop on the same unseen layout, and writes camera
//! PNGs and a summary — headless, no viewer needed.

use crate::commands::record::{record, report_text};
use crate::commands::replay::replay_to;
use crate::images::write_frame_pngs;
use crate::policy_source::{BUILTIN_POLICY, builtin_policy};
use crate::recording::SessionOptions;
use anyhow::{Context, Result};
use geomvla_model::checkpoint;
use geomvla_recorder::sim::Task;
use geomvla_viewer::cloud::DEMO_CLOUD_STRIDE;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::render3d::write_snapshots;
use geomvla_viewer::rerun_log::SinkSpec;
use geomvla_viewer::runtime::closed_loop::{RunOptions, run_sim};
use geomvla_viewer::runtime::replay::ReplayOptions;
use geomvla_viewer::runtime::runner::PolicyRunner;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Seconds of episode between two saved camera PNG sets.
const SAVE_EVERY_S: f64 = 1.0;
/// Control steps the closed-loop episode may take (the scripted expert needs about 420).
const CLOSED_LOOP_STEPS: usize = 900;

/// Runs the demo and returns the text summary it also writes to `out/summary.txt`.
pub fn run(
    station: Option<&Path>,
    task: Task,
    seed: u64,
    untrained: bool,
    out: &Path,
) -> Result<String> {
    let started = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // 1. One scripted episode, recorded to MCAP faster than real time.
    let session = out.join("session");
    if session.exists() {
        std::fs::remove_dir_all(&session)
            .with_context(|| format!("clearing the previous demo session {}", session.display()))?;
    }
    let report = record(SessionOptions {
        seed,
        station: station.map(Path::to_path_buf),
        fast: true,
        ..SessionOptions::scripted(task.name(), session.clone())
    })?;
    let entry = report
        .episodes
        .last()
        .context("the demo session recorded no episode")?;
    let episode: PathBuf = session.join(&entry.file);
    let record_s = started.elapsed().as_secs_f64();

    // 2. Camera PNGs every second, read back from the episode.
    let source = EpisodeSource::open(&episode)?;
    let frames_dir = out.join("frames");
    std::fs::create_dir_all(&frames_dir)
        .with_context(|| format!("creating {}", frames_dir.display()))?;
    let save_every = (SAVE_EVERY_S * source.meta().control_hz).round().max(1.0) as usize;
    let mut saved = 0usize;
    let mut last: Vec<*const ()> = Vec::new();
    for i in (0..source.len()).step_by(save_every) {
        for f in &source.step(i).frames {
            let ptr = Arc::as_ptr(f) as *const ();
            if last.contains(&ptr) {
                continue;
            }
            last.push(ptr);
            let stem = format!("{}_{:05}", f.frame.camera, i);
            write_frame_pngs(&f.frame, &frames_dir, &stem)?;
            saved += 1;
        }
    }

    // 3. The built-in trained GeomVLA (or a tiny untrained one), replayed on the recorded
    // observations into an .rrd.
    let (policy, ckpt_text) = if untrained {
        let ckpt = out.join("tiny_checkpoint");
        checkpoint::init_random("tiny", seed, &ckpt)
            .with_context(|| format!("writing {}", ckpt.display()))?;
        let text = format!("{} (tiny, UNTRAINED random weights)", ckpt.display());
        (PolicyRunner::load(&ckpt)?, text)
    } else {
        let p = builtin_policy()?;
        let text = format!(
            "{} (`{}` preset, trained; layout seed {seed} was not in its training data)",
            BUILTIN_POLICY,
            p.checkpoint().config.preset
        );
        (p, text)
    };
    let trained = policy.trained();
    let rrd = out.join("replay.rrd");
    let options = ReplayOptions {
        every: policy.horizon(),
        query_every: None,
        speed: None,
        seed,
        cloud_stride: DEMO_CLOUD_STRIDE,
    };
    let t = Instant::now();
    let (replay, stats) = replay_to(
        &source,
        Some(&policy),
        &SinkSpec::Save(rrd.clone()),
        &options,
    )?;
    let replay_s = t.elapsed().as_secs_f64();

    // 4. Headless snapshots of the debug view at the middle of the episode.
    let mid = source.len() / 2;
    let mut frame = source.frame(mid, DEMO_CLOUD_STRIDE / 2, policy.horizon())?;
    policy.annotate(&mut frame, source.station(), seed + mid as u64)?;
    let t = Instant::now();
    let snapshots = write_snapshots(&frame, &out.join("snapshots"))?;
    let snapshot_s = t.elapsed().as_secs_f64();

    // 5. The same policy in closed loop on the same (unseen) layout.
    let t = Instant::now();
    let station_cfg = crate::station::load_station(station)?;
    let closed = run_sim(
        &station_cfg,
        task,
        &policy.with_display_trajectories(false),
        None,
        &RunOptions {
            episodes: 1,
            seed,
            max_steps: CLOSED_LOOP_STEPS,
            ..RunOptions::default()
        },
        |_| {},
    )?;
    let closed_s = t.elapsed().as_secs_f64();
    let closed = closed
        .first()
        .context("the closed-loop run ran no episode")?;
    let rrd_bytes = std::fs::metadata(&rrd)
        .with_context(|| format!("reading {}", rrd.display()))?
        .len();
    let wall = started.elapsed().as_secs_f64();
    let mean = replay.mean_error();
    let summary = json!({
        "task": task.name(),
        "instruction": task.instruction(),
        "seed": seed,
        "episode": episode.display().to_string(),
        "success": entry.success,
        "episode_seconds": entry.duration_s,
        "control_hz": entry.health.control_hz,
        "healthy": entry.health.healthy,
        "steps": source.len(),
        "png_pairs_saved": saved,
        "record_wall_seconds": record_s,
        "checkpoint": ckpt_text,
        "checkpoint_trained": trained,
        "policy_queries": replay.queries.len(),
        "mean_query_ms": replay.mean_query_ms(),
        "mean_translation_error_mm": mean.map(|e| e.translation_m * 1e3),
        "mean_rotation_error_deg": mean.map(|e| e.rotation_deg),
        "mean_gripper_error": mean.map(|e| e.gripper),
        "rrd": rrd.display().to_string(),
        "rrd_bytes": rrd_bytes,
        "rerun_frames_logged": stats.logged,
        "rerun_frames_dropped": stats.dropped,
        "rerun_frames_failed": stats.errors,
        "mean_cloud_points": replay.mean_cloud_points,
        "replay_wall_seconds": replay_s,
        "snapshot_step": mid,
        "snapshots": snapshots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "snapshot_wall_seconds": snapshot_s,
        "closed_loop_success": closed.success,
        "closed_loop_steps": closed.steps,
        "closed_loop_queries": closed.queries,
        "closed_loop_stopped": closed.aborted,
        "closed_loop_wall_seconds": closed_s,
        "wall_seconds": wall,
    });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )
    .with_context(|| format!("writing {}", out.join("summary.json").display()))?;
    let text = format!(
        "task: {} (seed {seed})\ninstruction: {}\n{}episode: {} ({} steps, success: {})\n\
         frames: {saved} PNG pairs in {}\ncheckpoint: {}\n{}\
         rerun: {} ({:.1} MB, {}); open it with `rerun {}`\n\
         snapshots: {} PNGs of step {mid} in {} ({snapshot_s:.2} s)\n\
         closed loop on the same layout: {} after {} steps ({} queries, {closed_s:.1} s){}\n\
         wall time: {wall:.1} s (record {record_s:.1} s, replay {replay_s:.1} s)\n",
        task.name(),
        task.instruction(),
        report_text(&report),
        episode.display(),
        source.len(),
        if entry.success { "yes" } else { "no" },
        frames_dir.display(),
        ckpt_text,
        replay.text(),
        rrd.display(),
        rrd_bytes as f64 / 1e6,
        stats.counts_text(),
        rrd.display(),
        snapshots.len(),
        out.join("snapshots").display(),
        if closed.success { "success" } else { "failure" },
        closed.steps,
        closed.queries,
        closed
            .aborted
            .as_ref()
            .map_or(String::new(), |a| format!("; stopped: {a}")),
    );
    std::fs::write(out.join("summary.txt"), &text)
        .with_context(|| format!("writing {}", out.join("summary.txt").display()))?;
    Ok(text)
}
