//! `geomvla run --robot sim`: the policy in closed loop on the simulated station. Each query's
//! action chunk is executed (through IK, clamped to the joint limits and the per-tick step
//! limit) before the next query, as in the paper.

use std::sync::Arc;
use std::time::Instant;

use geomvla_recorder::arm::JOINTS;
use geomvla_recorder::robot::{ArmModel, IkOptions};
use geomvla_recorder::sim::{SimWorld, StationCameras, Task};
use geomvla_recorder::station::StationConfig;

use crate::debug_frame::{DebugFrame, EePathStep};
use crate::error::ViewerError;
use crate::policy_runner::PolicyRunner;
use crate::rerun_log::Logger;
use crate::robot_pose::pose_arm;
use crate::scene::{DEFAULT_CLOUD_STRIDE, camera_frame, lift_cloud};

/// Settings of a closed-loop run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunOptions {
    /// Episodes to run; episode `e` uses layout seed `seed + e`.
    pub episodes: usize,
    /// First layout seed (also seeds the policy's flow noise).
    pub seed: u64,
    /// Give up an episode after this many control steps.
    pub max_steps: usize,
    /// Steps of each chunk to execute before the next query (`None` = the whole chunk).
    pub execute: Option<usize>,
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
            cloud_stride: DEFAULT_CLOUD_STRIDE,
        }
    }
}

/// How one closed-loop episode ended.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// Layout seed.
    pub seed: u64,
    /// Whether the task's success predicate held at the end.
    pub success: bool,
    /// Control steps executed.
    pub steps: usize,
    /// Policy queries made.
    pub queries: usize,
    /// Mean policy query time, milliseconds.
    pub mean_query_ms: f64,
    /// Steps whose IK target was not reached exactly (the closest pose was commanded).
    pub ik_misses: usize,
    /// Why the episode stopped early (the policy refused an observation), if it did.
    pub aborted: Option<String>,
}

/// The debug frame of the world now (cameras rendered, arms posed).
fn observe(
    world: &SimWorld,
    cams: &mut StationCameras,
    models: &[Arc<ArmModel>],
    frame: u64,
    instruction: &str,
    cloud_stride: usize,
) -> Result<DebugFrame, ViewerError> {
    let station = &world.station;
    let mut cameras = Vec::with_capacity(station.cameras.len());
    for (c, cfg) in station.cameras.iter().enumerate() {
        let f = cams
            .render(world, c)
            .map_err(|e| ViewerError::Sim(e.to_string()))?;
        cameras.push(camera_frame(&f, cfg.intrinsics, world.camera_pose(c)));
    }
    let cloud = lift_cloud(&cameras, cloud_stride);
    Ok(DebugFrame {
        frame,
        time_s: frame as f64 * world.dt(),
        instruction: instruction.to_string(),
        cameras,
        cloud,
        arms: arm_poses(world, models),
        ..DebugFrame::default()
    })
}

fn arm_poses(world: &SimWorld, models: &[Arc<ArmModel>]) -> Vec<crate::debug_frame::ArmPose> {
    world
        .station
        .arms
        .iter()
        .enumerate()
        .map(|(a, cfg)| pose_arm(cfg, &models[a], &world.joint_state(a).position))
        .collect()
}

/// Joint targets that reach `step` (world frame) from the arm's current joints: IK for the
/// six arm joints (its closest solution when not exact) and the gripper from the openness.
pub fn joint_targets(world: &SimWorld, arm: usize, step: &EePathStep) -> ([f64; JOINTS], bool) {
    let cfg = &world.station.arms[arm];
    let now = world.joint_state(arm).position;
    let seed: [f64; 6] = std::array::from_fn(|i| now[i]);
    let target = cfg.t_base_arm.inverse() * step.pose;
    let opts = IkOptions {
        restarts: 0,
        ..IkOptions::default()
    };
    let (q, exact) = match cfg.follower.solve_ik(&target, &seed, &opts) {
        Ok(q) => (q, true),
        Err(e) => (e.best, false),
    };
    let mut out = [0.0; JOINTS];
    out[..6].copy_from_slice(&q);
    out[6] = cfg
        .gripper
        .follower_unnormalize(step.gripper_open.clamp(0.0, 1.0));
    (out, exact)
}

/// Runs `policy` on `task` for `options.episodes` episodes, logging to `logger` (frames are
/// dropped, never waited for, when it falls behind). `on_episode` sees each outcome.
pub fn run_sim(
    station: &StationConfig,
    task: Task,
    policy: &PolicyRunner,
    logger: Option<&Logger>,
    options: &RunOptions,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>, ViewerError> {
    let models: Vec<Arc<ArmModel>> = station
        .arms
        .iter()
        .map(|a| Arc::new(a.follower.clone()))
        .collect();
    let arms = policy.checkpoint().config.action.arms;
    if arms > station.arms.len() {
        return Err(ViewerError::Policy {
            checkpoint: policy.dir().clone(),
            message: format!(
                "the model controls {arms} arms; station `{}` has {}",
                station.name,
                station.arms.len()
            ),
        });
    }
    let mut outcomes = Vec::new();
    let mut frame_no = 0u64;
    for e in 0..options.episodes {
        let seed = options.seed + e as u64;
        let mut world = SimWorld::new(station.clone(), task.layout(seed));
        let mut cams = StationCameras::new(&world).map_err(|e| ViewerError::Sim(e.to_string()))?;
        if let Some(l) = logger {
            l.text(
                frame_no,
                0.0,
                "INFO",
                format!("episode {e}: {} (seed {seed})", task.instruction()),
            );
        }
        let mut out = EpisodeOutcome {
            seed,
            success: false,
            steps: 0,
            queries: 0,
            mean_query_ms: 0.0,
            ik_misses: 0,
            aborted: None,
        };
        let mut query_ms = 0.0;
        while out.steps < options.max_steps && !task.success(&world) {
            let mut frame = observe(
                &world,
                &mut cams,
                &models,
                frame_no,
                task.instruction(),
                options.cloud_stride,
            )?;
            let t = Instant::now();
            let policy_frame = match policy.query(&frame, station, seed ^ (out.steps as u64) << 20)
            {
                Ok((_, p)) => p,
                // An observation the policy cannot use (e.g. a view with no valid depth) ends
                // this episode as a failure; the run goes on with the next one.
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
            let chunk_len = policy_frame.actions.first().map_or(0, Vec::len);
            let execute = options
                .execute
                .unwrap_or(chunk_len)
                .clamp(1, chunk_len.max(1));
            let actions = policy_frame.actions.clone();
            frame.prediction = Some(policy_frame);
            if let Some(l) = logger {
                l.submit(frame);
            }
            for k in 0..execute {
                for (a, chunk) in actions.iter().enumerate().take(arms) {
                    let Some(step) = chunk.get(k) else { continue };
                    let (target, exact) = joint_targets(&world, a, step);
                    out.ik_misses += usize::from(!exact);
                    // `command` clamps to the joint limits and the per-tick step limit.
                    world.command(a, &target);
                }
                world.step();
                out.steps += 1;
                frame_no += 1;
                if let Some(l) = logger
                    && k + 1 < execute
                {
                    l.submit(DebugFrame {
                        frame: frame_no,
                        time_s: frame_no as f64 * world.dt(),
                        arms: arm_poses(&world, &models),
                        ..DebugFrame::default()
                    });
                }
            }
        }
        out.success = task.success(&world);
        out.mean_query_ms = query_ms / out.queries.max(1) as f64;
        if let Some(l) = logger {
            l.text(
                frame_no,
                frame_no as f64 * world.dt(),
                if out.success { "INFO" } else { "WARN" },
                format!(
                    "episode {e}: {} after {} steps{}",
                    if out.success { "success" } else { "failure" },
                    out.steps,
                    out.aborted
                        .as_ref()
                        .map_or(String::new(), |a| format!(" (stopped: {a})"))
                ),
            );
        }
        on_episode(&out);
        outcomes.push(out);
    }
    Ok(outcomes)
}
