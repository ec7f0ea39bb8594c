//! `geomvla inspect`: channels, rates, health and success of an episode file or a session.

use anyhow::{Result, bail};
use geomvla_recorder::episode::{
    EpisodeReader, HEALTHY_FRACTION, Health, MAX_GAP_PERIODS, Session, recover,
};
use std::fmt::Write;
use std::path::Path;

fn health_line(h: &Health) -> String {
    let mut s = format!(
        "control {:.1}/{:.0} Hz{}",
        h.control_hz,
        h.target_control_hz,
        flag(h.control_hz, h.target_control_hz)
    );
    let camera_gap_ms = MAX_GAP_PERIODS * 1000.0 / h.target_camera_fps;
    for (cam, fps) in &h.camera_fps {
        let _ = write!(
            s,
            " · {cam} {fps:.1}/{:.0} fps{}",
            h.target_camera_fps,
            flag(*fps, h.target_camera_fps)
        );
        if let Some(&gap) = h.camera_longest_gap_ms.get(cam)
            && gap > camera_gap_ms
        {
            let _ = write!(s, " (NO FRAME FOR {gap:.0} ms)");
        }
        if let Some(&n) = h.camera_unpaired.get(cam)
            && n > 0
        {
            let _ = write!(s, " ({n} unpaired)");
        }
    }
    if h.control_longest_gap_ms > MAX_GAP_PERIODS * 1000.0 / h.target_control_hz {
        let _ = write!(
            s,
            " · NO CONTROL TICK FOR {:.0} ms",
            h.control_longest_gap_ms
        );
    }
    let _ = write!(
        s,
        " · dropped {} · worst jitter {:.2} ms · {}",
        h.dropped_frames,
        h.worst_jitter_ms,
        if h.healthy { "healthy" } else { "UNHEALTHY" }
    );
    s
}

fn flag(rate: f64, target: f64) -> &'static str {
    if rate < HEALTHY_FRACTION * target {
        " (LOW)"
    } else {
        ""
    }
}

/// Describes one episode file.
pub fn episode(path: &Path) -> Result<String> {
    let r = EpisodeReader::open(path)?;
    let m = r.meta();
    let mut t = String::new();
    writeln!(t, "{}", path.display())?;
    writeln!(
        t,
        "episode {} · task {} · \"{}\" · robot {} · status {:?}{}",
        m.episode,
        m.task,
        m.instruction,
        m.robot,
        m.status,
        if r.is_complete() {
            ""
        } else {
            " · TRUNCATED (use --recover)"
        }
    )?;
    match m.success {
        Some(s) => writeln!(t, "success: {s}")?,
        None => writeln!(t, "success: unknown")?,
    }
    if let Some((a, b)) = r.time_range() {
        writeln!(t, "duration: {:.2} s", (b - a) as f64 / 1e9)?;
    }
    writeln!(
        t,
        "{:<32} {:<28} {:>8} {:>9}",
        "topic", "schema", "messages", "rate Hz"
    )?;
    for c in r.channels() {
        let target = if c.topic.ends_with("/joint_states")
            || c.topic == "/action"
            || c.topic.ends_with("/ee_pose")
        {
            Some(m.control_hz)
        } else if c.topic.ends_with("/color") || c.topic.ends_with("/depth") {
            Some(m.camera_fps)
        } else {
            None
        };
        let rate = c.rate_hz();
        writeln!(
            t,
            "{:<32} {:<28} {:>8} {:>9.2}{}",
            c.topic,
            c.schema_name,
            c.message_count,
            rate,
            target.map(|x| flag(rate, x)).unwrap_or("")
        )?;
    }
    match &m.health {
        Some(h) => writeln!(t, "health: {}", health_line(h))?,
        None => writeln!(t, "health: not recorded (episode not finished)")?,
    }
    Ok(t)
}

/// Describes a session directory from its index.
pub fn session(dir: &Path) -> Result<String> {
    let s = Session::open(dir)?;
    let mut t = String::new();
    writeln!(
        t,
        "session {} · {} episodes",
        dir.display(),
        s.entries().len()
    )?;
    let mut unhealthy = 0;
    for e in s.entries() {
        unhealthy += usize::from(!e.health.healthy);
        writeln!(
            t,
            "{} · {} · success {} · {:.1} s · {}",
            e.file,
            e.task,
            e.success,
            e.duration_s,
            health_line(&e.health)
        )?;
    }
    let ok = s.entries().iter().filter(|e| e.success).count();
    writeln!(t, "{ok} successful, {unhealthy} unhealthy")?;
    for f in s.unindexed()? {
        let stem = f.trim_end_matches(".mcap");
        writeln!(
            t,
            "{f} · NOT IN THE INDEX (cut off by a crash?) · repair: geomvla inspect {} --recover {}",
            dir.join(&f).display(),
            dir.join(format!("{stem}.recovered.mcap")).display()
        )?;
    }
    Ok(t)
}

/// `geomvla inspect <path> [--recover <out>]`.
pub fn run(path: &Path, recover_to: Option<&Path>) -> Result<String> {
    if let Some(out) = recover_to {
        if path.is_dir() {
            bail!(
                "--recover takes an episode file, {} is a directory",
                path.display()
            );
        }
        let r = recover(path, out)?;
        let mut t = format!(
            "recovered {} → {}: {} messages up to {:.3} s after the epoch, {} bytes lost{}\n",
            path.display(),
            out.display(),
            r.messages,
            r.last_ns as f64 / 1e9,
            r.lost_bytes,
            if r.source_complete {
                " (source was complete)"
            } else {
                ""
            }
        );
        if !r.skipped_chunks.is_empty() {
            t += &format!("skipped damaged chunks at offsets {:?}\n", r.skipped_chunks);
        }
        for (a, b) in &r.skipped_ranges {
            t += &format!("skipped damaged bytes {a}..{b}\n");
        }
        for (a, b) in &r.lost_time_ranges {
            t += &format!("lost messages logged from {a} to {b} ns\n");
        }
        for (topic, n) in &r.lost_messages {
            t += &format!("lost {n} messages on {topic}\n");
        }
        t += &episode(out)?;
        return Ok(t);
    }
    if path.is_dir() {
        session(path)
    } else {
        episode(path)
    }
}
