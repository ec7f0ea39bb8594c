//! Debug frames straight from the simulated station: the cameras rendered, their depth lifted
//! into a cloud, the follower posed, and what the scripted expert did over the next steps.
//! The GUI's live sim view and the renderer's tests and benchmarks draw these.

use super::Render3dError;
use crate::debug_frame::{ArmPose, CameraFrame, DebugFrame, EePathStep, RECORDED_FUTURE_STEPS};
use geomvla_recorder::sim::{SimWorld, StationCameras, Task, run_scripted};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::frame::RgbdFrame;
use std::sync::Arc;

use crate::body_poses::task_object_poses;
use crate::cloud::camera_frame;
pub use crate::cloud::lift_cloud;
use crate::robot_pose::gripper_open;

/// The frame of `world` as it is now: every camera rendered, the cloud lifted with
/// `cloud_stride`, every follower posed. `frame` numbers it on the timeline.
pub fn world_frame(
    world: &SimWorld,
    cameras: &mut StationCameras,
    frame: u64,
    instruction: &str,
    cloud_stride: usize,
) -> Result<DebugFrame, Render3dError> {
    let station = &world.station;
    let rendered: Vec<RgbdFrame> = cameras
        .render_all(world)
        .map_err(|e| Render3dError::Sim(e.to_string()))?;
    let cameras: Vec<CameraFrame> = rendered
        .iter()
        .enumerate()
        .map(|(i, f)| camera_frame(f, station.cameras[i].intrinsics, world.camera_pose(i)))
        .collect();
    let arms = station
        .arms
        .iter()
        .enumerate()
        .map(|(a, cfg)| ArmPose {
            name: cfg.name.clone(),
            model: Arc::new(cfg.follower.clone()),
            t_world_base: cfg.t_base_arm,
            joints: world.arms[a].position,
            finger: world.arms[a].finger,
            link_poses: world.link_poses(a),
            ee_pose: world.ee_pose(a),
        })
        .collect();
    let bodies = world.body_poses();
    Ok(DebugFrame {
        frame,
        time_s: world.time_ns as f64 * 1e-9,
        instruction: instruction.to_string(),
        cloud: lift_cloud(&cameras, cloud_stride),
        cameras,
        objects: task_object_poses(&bodies),
        body_names: bodies.into_iter().map(|b| (b.id, b.name)).collect(),
        arms,
        prediction: None,
        recorded_future: Vec::new(),
        action_error: None,
        alternatives: Vec::new(),
    })
}

/// Step `step` (≥ 1) of the scripted demonstration of `task` with layout `seed`, with the
/// expert's next [`RECORDED_FUTURE_STEPS`] end-effector poses as the recorded future.
pub fn scripted_frame(
    station: &StationConfig,
    task: Task,
    seed: u64,
    step: usize,
    cloud_stride: usize,
) -> Result<DebugFrame, Render3dError> {
    let mut world: Option<SimWorld> = None;
    let mut future: Vec<Vec<EePathStep>> = vec![Vec::new(); station.arms.len()];
    let outcome = run_scripted(station, task, seed, step + RECORDED_FUTURE_STEPS, |tick| {
        if tick.step == step {
            world = Some(tick.world.clone());
        } else if tick.step > step {
            for (a, path) in future.iter_mut().enumerate() {
                path.push(EePathStep {
                    pose: tick.world.ee_pose(a),
                    gripper_open: gripper_open(
                        &tick.world.station.arms[a],
                        tick.world.arms[a].position[6],
                    ),
                });
            }
        }
    });
    let world = world.ok_or_else(|| {
        Render3dError::Sim(format!(
            "the {} expert finished after {} steps, before step {step}",
            task.name(),
            outcome.steps
        ))
    })?;
    let mut cameras = StationCameras::new(&world).map_err(|e| Render3dError::Sim(e.to_string()))?;
    let mut f = world_frame(
        &world,
        &mut cameras,
        step as u64,
        task.instruction(),
        cloud_stride,
    )?;
    f.recorded_future = future;
    Ok(f)
}
