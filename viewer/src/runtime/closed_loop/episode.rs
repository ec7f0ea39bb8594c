//! One closed-loop episode: query the policy on the present frames, execute the chunk (or the
//! ensembled step) through IK, the joint limits and the per-tick step limit, watch the
//! operator's keys, and on the emergency stop hold the follower.

use std::sync::Arc;
use std::time::Instant;

use geomvla_recorder::clock::{Clock, Ticker};
use geomvla_recorder::devices::robot::Robot;
use geomvla_recorder::lifecycle::{EventSource, LifecycleEvent};
use geomvla_recorder::station::arm::JointState;

use super::targets::finite_targets;
use super::{EpisodeOutcome, LoopRobot, RunOptions, SimProgress, TemporalEnsemble};
use crate::body_poses::task_object_poses;
use crate::cloud::lift_cloud;
use crate::debug_frame::{CameraFrame, DebugFrame};
use crate::error::ViewerError;
use crate::rerun_log::Logger;
use crate::robot_pose::pose_arm;
use crate::runtime::policy_input::{ArmJoints, PolicyInput};
use crate::runtime::runner::PolicyRunner;

fn robot_err(e: impl std::fmt::Display) -> ViewerError {
    ViewerError::Robot(e.to_string())
}

/// What the operator asked for since the last poll.
#[derive(Default)]
pub(super) struct Keys {
    pub(super) next: bool,
    pub(super) stop: bool,
    mark: Option<bool>,
}

pub(super) fn poll(events: &mut Option<&mut dyn EventSource>, keys: &mut Keys) {
    if let Some(ev) = events {
        for e in ev.poll_events() {
            match e {
                LifecycleEvent::Next => keys.next = true,
                LifecycleEvent::Stop => keys.stop = true,
                LifecycleEvent::MarkSuccess => keys.mark = Some(true),
                LifecycleEvent::MarkFailure => keys.mark = Some(false),
                LifecycleEvent::ReRecord | LifecycleEvent::LeaderDone => {}
            }
        }
    }
}

/// Runs one episode on `r`; `success` is the task predicate where one exists.
#[allow(clippy::too_many_arguments)]
pub fn run_episode(
    r: &mut LoopRobot,
    policy: &PolicyRunner,
    logger: Option<&Logger>,
    options: &RunOptions,
    instruction: &str,
    seed: u64,
    frame_no: &mut u64,
    success: &dyn Fn(&dyn Robot) -> Option<bool>,
) -> Result<EpisodeOutcome, ViewerError> {
    let station = r.station;
    let arm = &station.arms[0];
    let model = Arc::new(arm.follower.clone());
    let hz = station.control_hz;
    // The step is also capped at one control period of the follower's velocity limits.
    let limits = r.robot.control_limits(hz);
    let mut out = EpisodeOutcome {
        seed,
        success: false,
        steps: 0,
        queries: 0,
        mean_query_ms: 0.0,
        ik_misses: 0,
        views_dropped: 0,
        aborted: None,
        emergency_stop: false,
        stop_action: None,
        progress: None,
    };
    let mut keys = Keys::default();
    let mut state: JointState = r.robot.read().map_err(robot_err)?;
    let mut last_command = state.position;
    let mut query_ms = 0.0;
    let time = |n: u64| n as f64 / hz;
    let mut ensemble = options.ensemble.map(TemporalEnsemble::new);
    'episode: while out.steps < options.max_steps && success(&*r.robot) != Some(true) {
        poll(&mut r.events, &mut keys);
        if keys.stop || keys.next {
            break;
        }
        // Without current frames (a camera failed or fell behind) the policy is not queried:
        // the follower holds its last target and the run ends saying which camera and why.
        let cameras = match r.frames.frames(&*r.robot, &state) {
            Ok(c) => c,
            Err(e) => {
                r.robot.command(&last_command).map_err(robot_err)?;
                return Err(e);
            }
        };
        // The policy reads the camera frames as they came; the debug frame (and its lifted
        // cloud) is built only for a logger, after the query.
        let objects = r
            .robot
            .world()
            .map_or_else(Vec::new, |w| task_object_poses(&w.body_poses()));
        let input = PolicyInput {
            cameras: &cameras,
            arms: &[ArmJoints {
                name: &arm.name,
                joints: &state.position,
            }],
            instruction,
            objects: &objects,
        };
        let t = Instant::now();
        let query = policy.query_input(input, station, seed ^ ((out.steps as u64) << 20));
        let logged = |cameras: Vec<CameraFrame>| DebugFrame {
            frame: *frame_no,
            time_s: time(*frame_no),
            instruction: instruction.to_string(),
            cloud: lift_cloud(&cameras, options.cloud_stride),
            cameras,
            arms: vec![pose_arm(arm, &model, &state.position)],
            ..DebugFrame::default()
        };
        let policy_frame = match query {
            Ok((_, p)) => p,
            // An observation the policy cannot use (e.g. no view with valid depth) ends this
            // episode as a failure; the run goes on with the next one.
            Err(e @ ViewerError::Policy { .. }) => {
                out.aborted = Some(e.to_string());
                if let Some(l) = logger {
                    l.submit(logged(cameras));
                }
                break;
            }
            Err(e) => return Err(e),
        };
        query_ms += t.elapsed().as_secs_f64() * 1e3;
        out.queries += 1;
        if !policy_frame.warnings.is_empty() {
            out.views_dropped += 1;
        }
        let chunk = policy_frame.actions.first().cloned().unwrap_or_default();
        let execute = options
            .execute
            .unwrap_or(if ensemble.is_some() { 1 } else { chunk.len() })
            .clamp(1, chunk.len().max(1));
        if let Some(e) = ensemble.as_mut() {
            e.push(out.steps, chunk.clone());
        }
        if let Some(l) = logger {
            l.submit(DebugFrame {
                prediction: Some(policy_frame),
                ..logged(cameras)
            });
        }
        // The query's time is not the control loop's lateness: a fresh ticker per chunk.
        let mut ticker = Ticker::new(Clock::new(), hz, r.pacing);
        for predicted in chunk.iter().take(execute) {
            let step = &match ensemble.as_mut() {
                Some(e) => e.action(out.steps).unwrap_or(*predicted),
                None => *predicted,
            };
            ticker.wait();
            poll(&mut r.events, &mut keys);
            if keys.stop {
                break 'episode;
            }
            // A NaN or infinite action (or IK answer) never becomes a goal: the follower
            // holds its last safe target and the episode ends saying why.
            let target = match finite_targets(arm, &state.position, step) {
                Ok((target, exact)) => {
                    out.ik_misses += usize::from(!exact);
                    target
                }
                Err(why) => {
                    out.aborted = Some(format!(
                        "chunk step {}: {why}; the follower holds its last target",
                        out.steps
                    ));
                    r.robot.command(&last_command).map_err(robot_err)?;
                    break 'episode;
                }
            };
            // Joint limits and the per-tick step before anything reaches the robot.
            let target = limits.clamp_step(&last_command, &target);
            r.robot.command(&target).map_err(robot_err)?;
            last_command = target;
            r.robot.step();
            if let Some(w) = r.robot.world() {
                SimProgress::observe(&mut out.progress, w, step.gripper_open < 0.5);
            }
            state = r.robot.read().map_err(robot_err)?;
            out.steps += 1;
            *frame_no += 1;
            if let Some(l) = logger {
                l.submit(DebugFrame {
                    frame: *frame_no,
                    time_s: time(*frame_no),
                    arms: vec![pose_arm(arm, &model, &state.position)],
                    ..DebugFrame::default()
                });
            }
            if out.steps >= options.max_steps {
                break;
            }
        }
    }
    if keys.stop {
        // Emergency stop: hold where the follower is now; if it cannot be read or commanded,
        // the driver's failure action (hold or torque off, as the rig says).
        out.emergency_stop = true;
        let held = match r.robot.read() {
            Ok(s) => r
                .robot
                .command(&s.position)
                .map_err(|e| format!("the hold command failed ({e})")),
            Err(e) => Err(format!("the follower could not be read ({e})")),
        };
        out.stop_action = Some(match held {
            Ok(()) => "held at its present position".to_string(),
            Err(why) => match r.robot.fail_safe() {
                Ok(action) => format!("{why}; failure action: {action}"),
                Err(e) => format!("{why}; FAILURE ACTION FAILED: {e}"),
            },
        });
    }
    out.success = keys.mark.or(success(&*r.robot)).unwrap_or(false);
    out.mean_query_ms = query_ms / out.queries.max(1) as f64;
    if let Some(l) = logger {
        l.text(
            *frame_no,
            time(*frame_no),
            if out.success { "INFO" } else { "WARN" },
            format!(
                "episode {seed}: {} after {} steps{}{}",
                if out.success { "success" } else { "failure" },
                out.steps,
                out.aborted
                    .as_ref()
                    .map_or(String::new(), |a| format!(" (stopped: {a})")),
                out.stop_action
                    .as_ref()
                    .map_or(String::new(), |a| format!(" (EMERGENCY STOP: {a})"))
            ),
        );
    }
    Ok(out)
}
