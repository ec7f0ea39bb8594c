//! `geomvla record`: teleoperated or scripted demonstrations into a session directory.

use anyhow::Result;
use clap::Args;
use geomvla_recorder::devices::leader::keyboard::KeyboardSource;
use geomvla_recorder::record::{RecorderStatus, SessionReport};
use std::path::PathBuf;

use crate::recording::{LeaderKind, RobotKind, SessionOptions, recorder};

/// `geomvla record` arguments.
#[derive(Args, Debug)]
pub struct RecordArgs {
    #[arg(long, value_enum, default_value = "sim")]
    pub robot: RobotKind,
    #[arg(long, value_enum, default_value = "scripted")]
    pub leader: LeaderKind,
    /// Task name (`geomvla sim tasks` lists the simulated ones).
    #[arg(long)]
    pub task: String,
    /// Instruction stored with every episode (default: the simulated task's).
    #[arg(long)]
    pub instruction: Option<String>,
    /// Episodes to keep.
    #[arg(long, default_value_t = 1)]
    pub episodes: u32,
    /// Session directory (created; episodes are numbered after existing ones).
    #[arg(long)]
    pub out: PathBuf,
    /// Layout seed of the first simulated episode (episode k uses seed + k).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dynamixel rig TOML (`--robot aloha` or `--leader aloha`).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Station TOML (default: the built-in simulated ALOHA2 station).
    #[arg(long)]
    pub station: Option<PathBuf>,
    /// Recording time limit per episode (s).
    #[arg(long, default_value_t = 60.0)]
    pub episode_time: f64,
    /// Countdown before each episode (s; default 3, scripted 0).
    #[arg(long)]
    pub countdown: Option<f64>,
    /// Reset period after each episode, teleop on, not recorded (s; default 10, scripted 0).
    #[arg(long)]
    pub reset_time: Option<f64>,
    /// A V4L2/UVC camera for a station camera at its size: `NAME=DEVICE` (colour only, e.g.
    /// `front=/dev/video0`) or `NAME=color:DEVICE,depth:DEVICE` (an RGB-D camera whose
    /// `Z16` depth node is registered to colour with the station's `depth_sensor`);
    /// repeatable, `--robot aloha` only.
    #[arg(long = "camera", value_name = "NAME=DEVICE")]
    pub cameras: Vec<String>,
    /// Simulated station with the scripted leader only: run faster than real time (stamps in
    /// simulated time, cameras in lockstep). The default is real-time 50 Hz pacing.
    #[arg(long)]
    pub fast: bool,
    /// Scripted leader only: push the follower off the expert's path by a smooth random offset
    /// of this standard deviation on every arm joint (radians; DART-style recovery data). The
    /// episode's leader topic keeps the expert's own targets; train on them with
    /// `geomvla train --actions leader`.
    #[arg(long, default_value_t = 0.0)]
    pub expert_noise: f64,
    /// Correlation time of `--expert-noise` (s).
    #[arg(long, default_value_t = 0.5)]
    pub expert_noise_time: f64,
}

impl From<RecordArgs> for SessionOptions {
    fn from(a: RecordArgs) -> Self {
        Self {
            robot: a.robot,
            leader: a.leader,
            task: a.task,
            instruction: a.instruction,
            episodes: a.episodes,
            out: a.out,
            seed: a.seed,
            rig: a.rig,
            station: a.station,
            episode_time: a.episode_time,
            countdown: a.countdown,
            reset_time: a.reset_time,
            cameras: a.cameras,
            fast: a.fast,
            expert_noise: a.expert_noise,
            expert_noise_time: a.expert_noise_time,
        }
    }
}

/// Runs a recording session; returns the text to print.
pub fn run(args: RecordArgs) -> Result<String> {
    Ok(report_text(&record(args.into())?))
}

/// Runs a recording session (lifecycle keys from the terminal when it is interactive, status
/// lines on stderr); returns the recorder's report.
pub fn record(args: SessionOptions) -> Result<SessionReport> {
    let (tx, rx) = crossbeam_channel::unbounded();
    let (mut recorder, keyboard_events) = recorder(&args, tx, None)?;
    let out = args.out.display().to_string();
    // Lifecycle keys from the terminal when it is interactive (the keyboard leader has them).
    if keyboard_events && std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        recorder = recorder.add_events(Box::new(KeyboardSource::terminal()?));
        eprintln!("keys: N next · R re-record · S/F mark success/failure · Q stop");
    }
    let printer = std::thread::spawn(move || {
        for s in rx {
            match s {
                RecorderStatus::Unindexed(files) => eprintln!(
                    "{out} holds episode files its index does not know (cut off by a crash?): \
                     {}; they are kept, new episodes are numbered after them; repair one with \
                     `geomvla inspect FILE --recover OUT.mcap`",
                    files.join(", ")
                ),
                RecorderStatus::Countdown { slot } => eprintln!("countdown: episode slot {slot}"),
                RecorderStatus::Recording { episode } => eprintln!("recording episode {episode}"),
                RecorderStatus::Saved(e) => eprintln!(
                    "saved {}: success {} · {:.1} s · {:.1} Hz control{}",
                    e.file,
                    e.success,
                    e.duration_s,
                    e.health.control_hz,
                    if e.health.healthy {
                        ""
                    } else {
                        " · UNHEALTHY"
                    }
                ),
                RecorderStatus::Failed(e) => eprintln!(
                    "EPISODE {} FAILED ({}): {}",
                    e.episode,
                    e.file,
                    e.error.as_deref().unwrap_or("writer error")
                ),
                RecorderStatus::Discarded { episode } => eprintln!("discarded episode {episode}"),
                RecorderStatus::Reset => eprintln!("reset period"),
                RecorderStatus::Stopped => break,
            }
        }
    });
    let report = recorder.run()?;
    let _ = printer.join();
    Ok(report)
}

/// What a recording session did, for the terminal.
pub fn report_text(report: &SessionReport) -> String {
    let mut text = format!("session {}\n", report.dir.display());
    let ok = report.episodes.iter().filter(|e| e.success).count();
    // Real-time pacing is the only one that measures timing (`realtime` is set exactly then):
    // under simulated pacing every tick is on time and every episode healthy by construction.
    let measured = report.control.realtime.is_some();
    text += &match measured {
        true => format!(
            "{} episodes, {ok} successful, {} unhealthy\n",
            report.episodes.len(),
            report.episodes.iter().filter(|e| !e.health.healthy).count()
        ),
        false => format!(
            "{} episodes, {ok} successful (simulated pacing: health not measured)\n",
            report.episodes.len()
        ),
    };
    let j = &report.control.jitter;
    text += &match measured {
        true => format!(
            "control loop: {} ticks, jitter p50 {:.3} ms p99 {:.3} ms worst {:.3} ms, {} deadlines skipped, {} ticks dropped\n",
            report.control.ticks,
            j.quantile(0.5) * 1e3,
            j.quantile(0.99) * 1e3,
            j.worst() * 1e3,
            report.control.skipped,
            report.control.dropped_ticks
        ),
        false => format!(
            "control loop: {} ticks, simulated pacing, no timing measured, {} ticks dropped\n",
            report.control.ticks, report.control.dropped_ticks
        ),
    };
    if let Some(why) = &report.control.first_rejection {
        text += &format!(
            "leader readings rejected on {} ticks (the follower held); first: {why}\n",
            report.control.rejected_ticks
        );
    }
    match &report.control.realtime {
        Some(Ok(())) => text += "control thread: SCHED_FIFO (real-time)\n",
        Some(Err(e)) => text += &format!("control thread: normal scheduling ({e})\n"),
        None => {}
    }
    for c in &report.cameras {
        text += &format!(
            "camera {}: {} frames recorded, {} dropped",
            c.camera, c.recorded, c.dropped
        );
        if let Some(e) = &c.error {
            text += &format!(", error: {e}");
        }
        text.push('\n');
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomvla_recorder::teleop::ControlReport;

    fn report(realtime: Option<Result<(), String>>) -> SessionReport {
        SessionReport {
            dir: "session".into(),
            episodes: Vec::new(),
            control: ControlReport {
                ticks: 100,
                realtime,
                ..Default::default()
            },
            cameras: Vec::new(),
        }
    }

    #[test]
    fn simulated_pacing_reports_no_timing_figures() {
        let simulated = report_text(&report(None));
        assert!(
            simulated.contains("simulated pacing, no timing measured"),
            "{simulated}"
        );
        assert!(simulated.contains("health not measured"), "{simulated}");
        assert!(!simulated.contains("jitter") && !simulated.contains("unhealthy"));
        let real = report_text(&report(Some(Ok(()))));
        assert!(
            real.contains("jitter p50") && real.contains("0 unhealthy"),
            "{real}"
        );
    }
}
