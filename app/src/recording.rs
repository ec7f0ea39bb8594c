//! A recording session's set-up, shared by `geomvla record` and the GUI's Collect screen:
//! [`SessionOptions`] (plain data) and [`recorder`], which checks them and builds the robot,
//! the leader, the cameras and the lifecycle.

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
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
use geomvla_recorder::record::{RecordOptions, Recorder, RecorderStatus};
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

/// A recording session: which robot, leader, task and cameras, where to, for how long. `geomvla
/// record` builds it from its arguments (`commands::record::RecordArgs`), the Collect screen from
/// its controls.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionOptions {
    pub robot: RobotKind,
    pub leader: LeaderKind,
    /// Task name (`geomvla sim tasks` lists the simulated ones).
    pub task: String,
    /// Instruction stored with every episode (default: the simulated task's).
    pub instruction: Option<String>,
    /// Episodes to keep.
    pub episodes: u32,
    /// Session directory (created; episodes are numbered after existing ones).
    pub out: PathBuf,
    /// Layout seed of the first simulated episode (episode k uses seed + k).
    pub seed: u64,
    /// Dynamixel rig TOML (`--robot aloha` or `--leader aloha`).
    pub rig: Option<PathBuf>,
    /// Station TOML (default: the built-in simulated ALOHA2 station).
    pub station: Option<PathBuf>,
    /// Recording time limit per episode (s).
    pub episode_time: f64,
    /// Countdown before each episode (s; default 3, scripted 0).
    pub countdown: Option<f64>,
    /// Reset period after each episode, teleop on, not recorded (s; default 10, scripted 0).
    pub reset_time: Option<f64>,
    /// A V4L2/UVC camera for a station camera at its size: `NAME=DEVICE` (colour only, e.g.
    /// `front=/dev/video0`) or `NAME=color:DEVICE,depth:DEVICE` (an RGB-D camera whose
    /// `Z16` depth node is registered to colour with the station's `depth_sensor`);
    /// repeatable, `--robot aloha` only.
    pub cameras: Vec<String>,
    /// Simulated station with the scripted leader only: run faster than real time (stamps in
    /// simulated time, cameras in lockstep). The default is real-time 50 Hz pacing.
    pub fast: bool,
    /// Scripted leader only: push the follower off the expert's path by a smooth random offset
    /// of this standard deviation on every arm joint (radians; DART-style recovery data). The
    /// episode's leader topic keeps the expert's own targets; train on them with
    /// `geomvla train --actions leader`.
    pub expert_noise: f64,
    /// Correlation time of `--expert-noise` (s).
    pub expert_noise_time: f64,
}

impl SessionOptions {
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
    args: &SessionOptions,
    status: Sender<RecorderStatus>,
    keys: Option<Receiver<u8>>,
) -> Result<(Recorder, bool)> {
    let station = crate::station::load_station(args.station.as_deref())?;
    let sim_task = Task::from_name(&args.task).ok();
    let options = record_options(args)?;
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
    let control_hz = station.control_hz;
    let station_for_cameras = station.clone();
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

/// What a session of `args` records (task, instruction, lifecycle, pacing, directory): the
/// options [`recorder`] builds with, and those a previewing station begins with.
pub fn record_options(args: &SessionOptions) -> Result<RecordOptions> {
    let sim_task = Task::from_name(&args.task).ok();
    let scripted = args.leader == LeaderKind::Scripted;
    let sweep = args.leader == LeaderKind::Sweep;
    let instruction = match (&args.instruction, sim_task) {
        (Some(i), _) => i.clone(),
        (None, _) if sweep => SWEEP_INSTRUCTION.to_string(),
        (None, Some(t)) => t.instruction().to_string(),
        (None, None) => bail!(
            "task `{}` is not a simulated task: give --instruction",
            args.task
        ),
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
    Ok(RecordOptions {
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
    })
}
