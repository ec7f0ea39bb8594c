//! The simulated station as a frame source: a scripted demonstration of a task, kept as world
//! states every few control steps and rendered when a frame is asked for.

use crate::frames::FrameSource;
use crate::jobs::Progress;
use geomvla_recorder::sim::{SimWorld, StationCameras, Task, run_scripted};
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::cloud::SIM_GUI_CLOUD_STRIDE;
use geomvla_viewer::debug_frame::RECORDED_FUTURE_STEPS;
use geomvla_viewer::debug_frame::{DebugFrame, EePathStep};
use geomvla_viewer::render3d::sim_frame::world_frame;

/// Control steps between two kept frames (10 Hz at the station's 50 Hz).
pub const STEPS_PER_FRAME: usize = 5;
/// Longest demonstration run (s).
const MAX_SECONDS: f64 = 60.0;

/// A scripted rollout of the simulated station.
pub struct SimRollout {
    task: Task,
    seed: u64,
    /// The world at every kept step (every [`STEPS_PER_FRAME`]-th, from step 1).
    worlds: Vec<SimWorld>,
    ee_paths: Vec<Vec<EePathStep>>,
    cameras: Option<StationCameras>,
}

impl SimRollout {
    /// Runs the `task` expert with layout `seed` to its end, reporting steps to `progress`.
    pub fn run(station: &StationConfig, task: Task, seed: u64, progress: &Progress) -> Self {
        let max_steps = (MAX_SECONDS * station.control_hz) as usize;
        progress.set_total(max_steps as u64);
        let mut worlds = Vec::new();
        let mut ee_paths = vec![Vec::new(); station.arms.len()];
        run_scripted(station, task, seed, max_steps, |tick| {
            progress.set_done(tick.step as u64);
            for (a, path) in ee_paths.iter_mut().enumerate() {
                let g = &tick.world.station.arms[a].gripper;
                path.push(EePathStep {
                    pose: tick.world.ee_pose(a),
                    gripper_open: g.follower_normalize(tick.world.arms[a].position[6]),
                });
            }
            if tick.step % STEPS_PER_FRAME == 1 || STEPS_PER_FRAME == 1 {
                worlds.push(tick.world.clone());
            }
        });
        progress.set_done(max_steps as u64);
        Self {
            task,
            seed,
            worlds,
            ee_paths,
            cameras: None,
        }
    }
}

impl FrameSource for SimRollout {
    fn describe(&self) -> String {
        format!("simulated {} (seed {})", self.task.name(), self.seed)
    }

    fn len(&self) -> usize {
        self.worlds.len()
    }

    fn station(&self) -> Option<&StationConfig> {
        self.worlds.first().map(|w| &w.station)
    }

    fn frame(&mut self, index: usize) -> Result<DebugFrame, String> {
        let world = self.worlds.get(index).ok_or_else(|| {
            format!(
                "frame {index} is past the end ({} frames)",
                self.worlds.len()
            )
        })?;
        let cameras = match &mut self.cameras {
            Some(c) => c,
            None => self
                .cameras
                .insert(StationCameras::new(world).map_err(|e| e.to_string())?),
        };
        let step = index * STEPS_PER_FRAME;
        let mut f = world_frame(
            world,
            cameras,
            index as u64,
            self.task.instruction(),
            SIM_GUI_CLOUD_STRIDE,
        )
        .map_err(|e| e.to_string())?;
        f.recorded_future = self
            .ee_paths
            .iter()
            .map(|p| {
                p.iter()
                    .skip(step + 1)
                    .take(RECORDED_FUTURE_STEPS)
                    .copied()
                    .collect()
            })
            .collect();
        Ok(f)
    }
}
