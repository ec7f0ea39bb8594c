//! `geomvla record`: teleoperated or scripted demonstrations into a session directory.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use crossbeam_channel::{Receiver, Sender};
use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::dynamixel::{DynamixelArm, RigConfig};
use geomvla_recorder::devices::leader::gamepad::GamepadSource;
use geomvla_recorder::devices::leader::keyboard::KeyboardSource;
use geomvla_recorder::devices::leader::{
    ArmLeader, CartesianLeader, Disturbance, Leader, ScriptedLeader, SweepLeader,
};
use geomvla_recorder::devices::robot::{ArmRobot, Robot, SimRobot};
use geomvla_recorder::episode::WriterOptions;
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::record::{RecordOptions, Recorder, RecorderStatus, SessionReport};
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::GripperCalibration;
use geomvla_recorder::station::arm::Arm;
use geomvla_recorder::teleop::ControlLoop;
use std::path::PathBuf;

/// Which follower is recorded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RobotKind {
    /// The simulated ALOHA2 station (cameras rendered).
    Sim,
    /// A real ALOHA2 side through its Dynamixel rig (`--rig`).
    Aloha,
}

/// What drives the follower.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LeaderKind {
    /// The task's scripted expert (simulated station only).
    Scripted,
    /// The real ALOHA leader arm of `--rig`, torque off.
    Aloha,
    /// A gamepad: sticks move the tool through IK, triggers the gripper.
    Gamepad,
    /// The terminal keyboard (raw mode): keys move the tool through IK.
    Keyboard,
    /// The calibration sweep: the follower visits fixed poses with the wrist camera looking
    /// at the table from several sides, then returns (for `geomvla calib refine`).
    Sweep,
}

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

impl RecordArgs {
    /// One episode of the scripted `task` expert on the built-in simulated station, layout seed
    /// 0, in real time, into `out`: the command line's defaults (set fields to change them).
    pub fn scripted(task: &str, out: PathBuf) -> Self {
        Self {
            robot: RobotKind::Sim,
            leader: LeaderKind::Scripted,
            task: task.into(),
            instruction: None,
            episodes: 1,
            out,
            seed: 0,
            rig: None,
            station: None,
            episode_time: 60.0,
            countdown: None,
            reset_time: None,
            cameras: Vec::new(),
            fast: false,
            expert_noise: 0.0,
            expert_noise_time: 0.5,
        }
    }
}

/// The instruction stored with calibration sweeps unless `--instruction` is given.
pub const SWEEP_INSTRUCTION: &str = "calibration sweep";

fn secs(s: f64, what: &str) -> Result<u64> {
    if !(s.is_finite() && s >= 0.0) {
        bail!("--{what} must be a non-negative number of seconds, got {s}");
    }
    Ok((s * 1e9) as u64)
}

/// Builds the recorder of a session (robot, leader, cameras, lifecycle) reporting progress to
/// `status`: `geomvla record` and the GUI's Collect screen both run what this returns. With
/// `keys`, the keyboard leader reads key presses from that channel instead of the terminal.
/// Also returns whether lifecycle keys still need a source (every leader but the keyboard).
pub fn recorder(
    args: &RecordArgs,
    status: Sender<RecorderStatus>,
    keys: Option<Receiver<u8>>,
) -> Result<(Recorder, bool)> {
    let station = crate::station::load_station(args.station.as_deref())?;
    let sim_task = Task::from_name(&args.task).ok();
    let rig = match &args.rig {
        Some(p) => Some(RigConfig::load(p)?),
        None => None,
    };
    let need_rig = || {
        rig.clone()
            .with_context(|| "--robot aloha and --leader aloha need --rig <rig.toml>")
    };
    let scripted = args.leader == LeaderKind::Scripted;
    if scripted && args.robot != RobotKind::Sim {
        bail!("--leader scripted needs --robot sim (the expert plans in the simulated world)");
    }
    if args.expert_noise != 0.0 && !scripted {
        bail!("--expert-noise is only for --leader scripted (it disturbs the scripted expert)");
    }
    let sweep = args.leader == LeaderKind::Sweep;
    if args.fast && !(args.robot == RobotKind::Sim && (scripted || sweep)) {
        bail!(
            "--fast is only for --robot sim with --leader scripted or sweep (teleop runs in real time)"
        );
    }
    let instruction = match (&args.instruction, sim_task) {
        (Some(i), _) => i.clone(),
        (None, _) if sweep => SWEEP_INSTRUCTION.to_string(),
        (None, Some(t)) => t.instruction().to_string(),
        (None, None) => bail!(
            "task `{}` is not a simulated task: give --instruction",
            args.task
        ),
    };
    let arm = &station.arms[0];
    let mut gripper = arm.gripper;
    let robot: Box<dyn Robot> = match args.robot {
        RobotKind::Sim => {
            let task = sim_task.with_context(|| {
                format!(
                    "--robot sim needs a simulated task; `{}` is not one (see `geomvla sim tasks`)",
                    args.task
                )
            })?;
            Box::new(SimRobot::new(station.clone(), task, args.seed))
        }
        RobotKind::Aloha => {
            let rig = need_rig()?;
            gripper = GripperCalibration {
                leader_open: rig.gripper.leader.open,
                leader_close: rig.gripper.leader.close,
                follower_open: rig.gripper.follower.open,
                follower_close: rig.gripper.follower.close,
                ..gripper
            };
            let follower = DynamixelArm::connect(&rig.follower)?;
            Box::new(ArmRobot::new(
                Box::new(follower),
                rig.follower.limits(),
                Some(arm.follower.clone()),
            )?)
        }
    };
    let mut keyboard_events = true;
    let leader: Box<dyn Leader> = match args.leader {
        LeaderKind::Scripted => {
            let leader = ScriptedLeader::new(sim_task.expect("checked: sim robot"), gripper);
            // Any value but 0 builds the disturbance, which refuses a negative or non-finite one.
            Box::new(if args.expert_noise != 0.0 {
                leader.with_disturbance(
                    Disturbance::new(args.expert_noise, args.expert_noise_time, args.seed)
                        .map_err(|e| anyhow::anyhow!("--expert-noise: {e}"))?,
                )
            } else {
                leader
            })
        }
        LeaderKind::Sweep => Box::new(SweepLeader::new(gripper)),
        LeaderKind::Aloha => {
            let leader: Box<dyn Arm> = Box::new(DynamixelArm::connect(&need_rig()?.leader)?);
            Box::new(ArmLeader::new(leader)?)
        }
        LeaderKind::Gamepad => Box::new(CartesianLeader::new(
            arm.follower.clone(),
            gripper,
            Box::new(GamepadSource::open()?),
        )),
        LeaderKind::Keyboard => {
            keyboard_events = false;
            let source = match keys {
                Some(rx) => KeyboardSource::from_keys(rx),
                None => KeyboardSource::terminal()?,
            };
            Box::new(CartesianLeader::new(
                arm.follower.clone(),
                gripper,
                Box::new(source),
            ))
        }
    };
    // Scripted leaders start at once on the simulator; the sweep on a real arm gives the
    // operator a countdown, and needs no reset (it returns to where it started).
    let idle = if scripted || (sweep && args.robot == RobotKind::Sim) {
        0.0
    } else {
        3.0
    };
    let lifecycle = LifecycleConfig {
        countdown_ns: secs(args.countdown.unwrap_or(idle), "countdown")?,
        time_limit_ns: secs(args.episode_time, "episode-time")?,
        reset_ns: secs(
            args.reset_time
                .unwrap_or(if scripted || sweep { 0.0 } else { 10.0 }),
            "reset-time",
        )?,
        episodes: args.episodes,
    };
    let control_hz = station.control_hz;
    let station_for_cameras = station.clone();
    let options = RecordOptions {
        task: args.task.clone(),
        instruction,
        sim_task,
        robot: match args.robot {
            RobotKind::Sim => "aloha2-sim".into(),
            RobotKind::Aloha => "aloha2".into(),
        },
        seed: args.seed,
        lifecycle,
        pacing: if args.fast {
            Pacing::Simulated
        } else {
            Pacing::RealTime
        },
        writer: WriterOptions {
            queue_capacity: 256,
            ..WriterOptions::default()
        },
        write: true,
        out: args.out.clone(),
    };
    let control = ControlLoop::new(robot, leader, gripper, control_hz);
    let mut recorder = Recorder::new(station, control, options).with_status(status);
    if args.robot == RobotKind::Sim {
        if !args.cameras.is_empty() {
            bail!("--camera is for --robot aloha; the simulated station renders its own cameras");
        }
        recorder = recorder.with_sim_cameras();
    }
    for camera in crate::camera_args::open(&args.cameras, &station_for_cameras, recorder.clock())? {
        recorder = recorder.add_camera(camera);
    }
    Ok((recorder, keyboard_events))
}

/// Runs a recording session; returns the text to print.
pub fn run(args: RecordArgs) -> Result<String> {
    Ok(report_text(&record(args)?))
}

/// Runs a recording session from the command line; returns the recorder's report.
pub fn record(args: RecordArgs) -> Result<SessionReport> {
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
