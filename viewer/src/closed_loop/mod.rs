//! `geomvla run`: the policy in closed loop on a robot — the simulated station or a real
//! follower. Each query's action chunk is executed (through IK, clamped to the joint limits
//! and the per-tick step limit) before the next query, as in the paper. On a real robot the
//! loop runs at the control rate, `N` ends an episode, `S`/`F` mark it and `Q`/Esc is the
//! emergency stop: the follower holds its position and the run ends.

pub mod ensemble;
pub mod frames;

use std::sync::Arc;
use std::time::Instant;

use geomvla_recorder::clock::{Clock, Pacing, Ticker};
use geomvla_recorder::devices::robot::{Robot, SimRobot};
use geomvla_recorder::lifecycle::{EventSource, LifecycleEvent};
use geomvla_recorder::sim::{SimWorld, Task};
use geomvla_recorder::station::arm::{JOINTS, JointState, first_non_finite};
use geomvla_recorder::station::kinematics::IkOptions;
use geomvla_recorder::station::{ArmConfig, StationConfig};

use crate::debug_frame::{DebugFrame, EePathStep};
use crate::error::ViewerError;
use crate::policy_runner::PolicyRunner;
use crate::rerun_log::Logger;
use crate::robot_pose::pose_arm;
use crate::scene::{DEFAULT_CLOUD_STRIDE, lift_cloud};
pub use ensemble::TemporalEnsemble;
pub use frames::{FrameSource, LiveFrames, SimFrames, camera_pose};

/// Settings of a closed-loop run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunOptions {
    /// Episodes to run; simulated episode `e` uses layout seed `seed + e`.
    pub episodes: usize,
    /// First layout seed (also seeds the policy's flow noise).
    pub seed: u64,
    /// End an episode after this many control steps.
    pub max_steps: usize,
    /// Steps of each chunk to execute before the next query (`None` = the whole chunk, or
    /// one step with `ensemble`).
    pub execute: Option<usize>,
    /// Temporal ensembling with this decay `m` (see [`TemporalEnsemble`]): each step's
    /// command is the weighted mean of every overlapping chunk's prediction for it.
    pub ensemble: Option<f64>,
    /// Pixel stride of the lifted cloud that is logged.
    pub cloud_stride: usize,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            episodes: 1,
            seed: 0,
            max_steps: 1500,
            execute: None,
            ensemble: None,
            cloud_stride: DEFAULT_CLOUD_STRIDE,
        }
    }
}

/// How one closed-loop episode ended.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// Layout seed (simulation) or episode number (real robot).
    pub seed: u64,
    /// The task's success predicate (simulation) or the operator's mark (real robot).
    pub success: bool,
    /// Control steps executed.
    pub steps: usize,
    /// Policy queries made.
    pub queries: usize,
    /// Mean policy query time, milliseconds.
    pub mean_query_ms: f64,
    /// Steps whose IK target was not reached exactly (the closest pose was commanded).
    pub ik_misses: usize,
    /// Queries that left a camera view out for lack of valid depth (the policy acted on the
    /// others; each warning was logged).
    pub views_dropped: usize,
    /// Why the episode stopped early (the policy refused an observation), if it did.
    pub aborted: Option<String>,
    /// The emergency stop was pressed: the follower holds and the run ends.
    pub emergency_stop: bool,
    /// What the emergency stop did to the follower, when it was pressed: held at its
    /// present position, or why that failed and what the failure action did instead.
    pub stop_action: Option<String>,
    /// How close the episode came, on the simulated station: see [`SimProgress`].
    pub progress: Option<SimProgress>,
}

/// Partial progress of a simulated episode, for policies that do not succeed yet.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimProgress {
    /// Closest the follower's tool centre came to the centre of any graspable object, metres.
    pub closest_approach_m: f64,
    /// Farthest the tool centre got from where it was after the first step, metres (a
    /// policy that hovers at its start pose shows here).
    pub farthest_from_start_m: f64,
    /// Where the tool centre was after the first step.
    start: [f64; 3],
    /// Control steps during which the follower held an object.
    pub steps_holding: usize,
    /// How far the tool centre was from the centre of the nearest graspable object when the
    /// policy first commanded the gripper closed (open probability under one half), metres;
    /// `None` if it never did. A policy that closes far from every object has not found one.
    pub first_close_m: Option<f64>,
}

impl SimProgress {
    /// Updates with the world after one control step (arm 0 is the follower) whose command
    /// closed the gripper (`closing`) or not.
    fn observe(progress: &mut Option<SimProgress>, world: &SimWorld, closing: bool) {
        let tool = world.ee_pose(0).translation.vector;
        let closest = world
            .objects
            .iter()
            .filter(|o| o.graspable)
            .map(|o| (o.pose.translation.vector - tool).norm())
            .fold(f64::INFINITY, f64::min);
        let held = world.objects.iter().any(|o| o.held);
        let p = progress.get_or_insert(SimProgress {
            closest_approach_m: f64::INFINITY,
            farthest_from_start_m: 0.0,
            start: [tool.x, tool.y, tool.z],
            steps_holding: 0,
            first_close_m: None,
        });
        if closing && p.first_close_m.is_none() {
            p.first_close_m = Some(closest);
        }
        p.closest_approach_m = p.closest_approach_m.min(closest);
        let moved = (tool - nalgebra::Vector3::from(p.start)).norm();
        p.farthest_from_start_m = p.farthest_from_start_m.max(moved);
        p.steps_holding += usize::from(held);
    }
}

/// Joint targets that reach `step` (world frame) from the joints `now`: IK for the six arm
/// joints (its closest solution when not exact; `false` then) and the gripper from the
/// openness.
pub fn joint_targets(
    arm: &ArmConfig,
    now: &[f64; JOINTS],
    step: &EePathStep,
) -> ([f64; JOINTS], bool) {
    let seed: [f64; 6] = std::array::from_fn(|i| now[i]);
    let target = arm.t_base_arm.inverse() * step.pose;
    let opts = IkOptions {
        restarts: 0,
        ..IkOptions::default()
    };
    let (q, exact) = match arm.follower.solve_ik(&target, &seed, &opts) {
        Ok(q) => (q, true),
        Err(e) => (e.best, false),
    };
    let mut out = [0.0; JOINTS];
    out[..6].copy_from_slice(&q);
    out[6] = arm
        .gripper
        .follower_unnormalize(step.gripper_open.clamp(0.0, 1.0));
    (out, exact)
}

/// [`joint_targets`] for a chunk step whose pose and gripper are finite, or why not: `Err`
/// names the non-finite part of the step or of the IK answer.
fn finite_targets(
    arm: &ArmConfig,
    now: &[f64; JOINTS],
    step: &EePathStep,
) -> Result<([f64; JOINTS], bool), String> {
    let t = step.pose.translation.vector;
    let q = step.pose.rotation.coords;
    if !(t.iter().all(|v| v.is_finite()) && q.iter().all(|v| v.is_finite())) {
        return Err(format!(
            "non-finite end-effector pose from the policy (translation {:?}, rotation {:?})",
            t.as_slice(),
            q.as_slice()
        ));
    }
    if !step.gripper_open.is_finite() {
        return Err(format!(
            "non-finite gripper openness {} from the policy",
            step.gripper_open
        ));
    }
    let (target, exact) = joint_targets(arm, now, step);
    match first_non_finite(&target) {
        Some(bad) => Err(format!("non-finite IK joint target {bad}")),
        None => Ok((target, exact)),
    }
}

/// One robot, its cameras and (for real robots) the operator's keys.
pub struct LoopRobot<'a> {
    /// The follower (arm 0 of `station`).
    pub robot: &'a mut dyn Robot,
    /// Its cameras.
    pub frames: &'a mut dyn FrameSource,
    /// Keys: `Next`, `MarkSuccess`/`MarkFailure`, `Stop` (emergency stop).
    pub events: Option<&'a mut dyn EventSource>,
    /// Real time for hardware, simulated time for the simulator.
    pub pacing: Pacing,
    /// The station (cameras, arm calibration).
    pub station: &'a StationConfig,
}

fn robot_err(e: impl std::fmt::Display) -> ViewerError {
    ViewerError::Robot(e.to_string())
}

/// What the operator asked for since the last poll.
#[derive(Default)]
struct Keys {
    next: bool,
    stop: bool,
    mark: Option<bool>,
}

fn poll(events: &mut Option<&mut dyn EventSource>, keys: &mut Keys) {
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
        let cloud = lift_cloud(&cameras, options.cloud_stride);
        let mut frame = DebugFrame {
            frame: *frame_no,
            time_s: time(*frame_no),
            instruction: instruction.to_string(),
            cameras,
            cloud,
            arms: vec![pose_arm(arm, &model, &state.position)],
            ..DebugFrame::default()
        };
        let t = Instant::now();
        let policy_frame = match policy.query(&frame, station, seed ^ ((out.steps as u64) << 20)) {
            Ok((_, p)) => p,
            // An observation the policy cannot use (e.g. no view with valid depth) ends this
            // episode as a failure; the run goes on with the next one.
            Err(e @ ViewerError::Policy { .. }) => {
                out.aborted = Some(e.to_string());
                if let Some(l) = logger {
                    l.submit(frame);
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
        frame.prediction = Some(policy_frame);
        if let Some(l) = logger {
            l.submit(frame);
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

fn check_arms(policy: &PolicyRunner, station: &StationConfig) -> Result<(), ViewerError> {
    let arms = policy.checkpoint().config.action.arms;
    if arms != 1 {
        return Err(ViewerError::Policy {
            checkpoint: policy.dir().clone(),
            message: format!(
                "closed-loop runs drive one follower arm; this model controls {arms} (station `{}`)",
                station.name
            ),
        });
    }
    Ok(())
}

/// Runs `policy` on the simulated station's `task` for `options.episodes` episodes, logging
/// to `logger` (frames are dropped, never waited for, when it falls behind). `on_episode`
/// sees each outcome.
pub fn run_sim(
    station: &StationConfig,
    task: Task,
    policy: &PolicyRunner,
    logger: Option<&Logger>,
    options: &RunOptions,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>, ViewerError> {
    check_arms(policy, station)?;
    let mut outcomes = Vec::new();
    let mut frame_no = 0u64;
    for e in 0..options.episodes {
        let seed = options.seed + e as u64;
        let mut robot = SimRobot::new(station.clone(), task, seed);
        let mut frames = SimFrames::default();
        if let Some(l) = logger {
            l.text(
                frame_no,
                frame_no as f64 / station.control_hz,
                "INFO",
                format!("episode {e}: {} (seed {seed})", task.instruction()),
            );
        }
        let mut r = LoopRobot {
            robot: &mut robot,
            frames: &mut frames,
            events: None,
            pacing: Pacing::Simulated,
            station,
        };
        let success = |r: &dyn Robot| r.world().map(|w| task.success(w));
        let out = run_episode(
            &mut r,
            policy,
            logger,
            options,
            task.instruction(),
            seed,
            &mut frame_no,
            &success,
        )?;
        on_episode(&out);
        outcomes.push(out);
    }
    Ok(outcomes)
}

/// Runs `policy` on a real follower in real time. Between episodes the follower holds while
/// the operator resets the scene and presses `N`; `Q`/Esc stops at once.
pub fn run_robot(
    r: &mut LoopRobot,
    instruction: &str,
    policy: &PolicyRunner,
    logger: Option<&Logger>,
    options: &RunOptions,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>, ViewerError> {
    check_arms(policy, r.station)?;
    let mut outcomes = Vec::new();
    let mut frame_no = 0u64;
    for e in 0..options.episodes {
        if e > 0 {
            // Wait for the operator: N starts the next episode, Q stops.
            let mut keys = Keys::default();
            let mut ticker = Ticker::new(Clock::new(), r.station.control_hz, r.pacing);
            while !keys.next && !keys.stop {
                ticker.wait();
                poll(&mut r.events, &mut keys);
                if r.events.is_none() {
                    keys.next = true;
                }
            }
            if keys.stop {
                break;
            }
        }
        let out = run_episode(
            r,
            policy,
            logger,
            options,
            instruction,
            e as u64,
            &mut frame_no,
            &|_| None,
        )?;
        let stop = out.emergency_stop;
        on_episode(&out);
        outcomes.push(out);
        if stop {
            break;
        }
    }
    Ok(outcomes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_tracks_the_closest_approach_and_the_steps_holding() {
        let station = StationConfig::builtin_sim().unwrap();
        let mut world = SimWorld::new(station, Task::StackBlocks.layout(0));
        let tool = world.ee_pose(0).translation.vector;
        let nearest = world
            .objects
            .iter()
            .map(|o| (o.pose.translation.vector - tool).norm())
            .fold(f64::INFINITY, f64::min);
        let mut p = None;
        SimProgress::observe(&mut p, &world, false);
        let first = p.unwrap();
        assert!((first.closest_approach_m - nearest).abs() < 1e-12);
        assert_eq!(first.steps_holding, 0);
        assert_eq!(first.first_close_m, None);
        // A block under the tool and held: the approach drops to zero, holding counts.
        world.objects[0].pose.translation.vector = tool;
        world.objects[0].held = true;
        SimProgress::observe(&mut p, &world, false);
        SimProgress::observe(&mut p, &world, false);
        let p = p.unwrap();
        assert!(p.closest_approach_m < 1e-12);
        assert_eq!(p.steps_holding, 2);
        assert_eq!(p.farthest_from_start_m, 0.0);
        // The waist turns: the tool's distance from where it started is the farthest so far.
        let mut world = SimWorld::new(
            StationConfig::builtin_sim().unwrap(),
            Task::StackBlocks.layout(0),
        );
        let mut p = None;
        SimProgress::observe(&mut p, &world, false);
        let mut q = world.joint_state(0).position;
        q[0] += 0.2;
        for _ in 0..100 {
            world.command(0, &q);
            world.step();
        }
        let moved = (world.ee_pose(0).translation.vector - tool).norm();
        SimProgress::observe(&mut p, &world, false);
        let far = p.unwrap().farthest_from_start_m;
        assert!(moved > 0.02, "the tool moved {moved} m");
        assert!((far - moved).abs() < 1e-12, "{far} vs {moved}");
    }

    #[test]
    fn progress_keeps_the_distance_of_the_first_close_command() {
        let station = StationConfig::builtin_sim().unwrap();
        let mut world = SimWorld::new(station, Task::StackBlocks.layout(0));
        let nearest = |w: &SimWorld| {
            let tool = w.ee_pose(0).translation.vector;
            w.objects
                .iter()
                .filter(|o| o.graspable)
                .map(|o| (o.pose.translation.vector - tool).norm())
                .fold(f64::INFINITY, f64::min)
        };
        let mut p = None;
        SimProgress::observe(&mut p, &world, false);
        let at_first_close = nearest(&world);
        SimProgress::observe(&mut p, &world, true);
        assert_eq!(p.unwrap().first_close_m, Some(at_first_close));
        // Later closes, nearer or not, do not replace the first.
        let tool = world.ee_pose(0).translation.vector;
        world.objects[0].pose.translation.vector = tool;
        SimProgress::observe(&mut p, &world, true);
        let p = p.unwrap();
        assert!(at_first_close > 0.05, "{at_first_close}");
        assert_eq!(p.first_close_m, Some(at_first_close));
        assert!(p.closest_approach_m < 1e-12);
    }
}
