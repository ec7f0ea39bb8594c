//! A recorded episode as debug frames: cameras, lifted cloud, posed follower and what the
//! demonstrator did next, step by step.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use geomvla_recorder::episode::messages::body_poses_from_msg;
use geomvla_recorder::episode::schema::geomvla;
use geomvla_recorder::episode::{EpisodeMeta, EpisodeReader, Step, topics};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::kinematics::ArmModel;
use nalgebra::Isometry3;

use crate::body_poses::{BodyPoseTimeline, task_object_poses};
use crate::cloud::{lift_cloud, step_cameras};
use crate::debug_frame::{DebugFrame, EePathStep};
use crate::error::ViewerError;
use crate::robot_pose::{gripper_open, pose_arm};

/// An opened episode with all its steps in memory (frames are shared between steps).
pub struct EpisodeSource {
    path: PathBuf,
    meta: EpisodeMeta,
    station: StationConfig,
    models: Vec<Arc<ArmModel>>,
    steps: Vec<Step>,
    /// Episode arm index → station arm index.
    arm_index: Vec<usize>,
    /// The simulated bodies' names by id (empty off the simulator).
    body_names: Vec<(u16, String)>,
    /// The recorded body poses, read on the first [`EpisodeSource::object_poses`] of an
    /// episode that has them (`Err`: why they could not be read).
    body_poses: OnceLock<Result<Option<BodyPoseTimeline>, String>>,
}

/// The names of the bodies in the episode's first `/sim/body_poses` message (they do not change
/// within an episode); none when it has no body poses.
fn body_names(reader: &EpisodeReader, path: &Path) -> Result<Vec<(u16, String)>, ViewerError> {
    if reader
        .channel(topics::BODY_POSES)
        .is_none_or(|c| c.message_count == 0)
    {
        return Ok(Vec::new());
    }
    for msg in reader.messages() {
        let msg = msg?;
        if msg.channel.topic != topics::BODY_POSES {
            continue;
        }
        let m: geomvla::BodyPoses = msg.decode(path)?;
        let bodies = body_poses_from_msg(&m).map_err(|e| ViewerError::Mismatch {
            path: path.to_path_buf(),
            message: format!("{} at {} ns: {e}", topics::BODY_POSES, msg.log_time),
        })?;
        return Ok(bodies.into_iter().map(|b| (b.id, b.name)).collect());
    }
    Ok(Vec::new())
}

impl EpisodeSource {
    /// Opens an episode and reads every step; the station comes from its attachments.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ViewerError> {
        let path = path.as_ref().to_path_buf();
        let reader = EpisodeReader::open(&path)?;
        let station = reader.station()?;
        let meta = reader.meta().clone();
        let steps = reader.steps().collect::<Result<Vec<_>, _>>()?;
        let body_names = body_names(&reader, &path)?;
        let mismatch = |message: String| ViewerError::Mismatch {
            path: path.clone(),
            message,
        };
        if steps.is_empty() {
            return Err(mismatch("the episode has no steps".into()));
        }
        let arm_index = meta
            .arms
            .iter()
            .map(|name| {
                station
                    .arms
                    .iter()
                    .position(|a| &a.name == name)
                    .ok_or_else(|| mismatch(format!("arm `{name}` is not in the station config")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let models = station
            .arms
            .iter()
            .map(|a| Arc::new(a.follower.clone()))
            .collect();
        Ok(Self {
            path,
            meta,
            station,
            models,
            steps,
            arm_index,
            body_names,
            body_poses: OnceLock::new(),
        })
    }

    /// The episode file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The episode metadata.
    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    /// The station the episode was recorded on.
    pub fn station(&self) -> &StationConfig {
        &self.station
    }

    /// Number of steps (control ticks).
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether the episode has no steps (never true for an opened source).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// The raw recorded step `i`.
    pub fn step(&self, i: usize) -> &Step {
        &self.steps[i]
    }

    /// Seconds from the first step to step `i`.
    pub fn time_s(&self, i: usize) -> f64 {
        (self.steps[i]
            .stamp_ns
            .saturating_sub(self.steps[0].stamp_ns)) as f64
            * 1e-9
    }

    /// The debug frame of step `i` (no prediction): cameras, the cloud lifted every
    /// `cloud_stride` pixels, the posed follower arms and the recorded end-effector path of
    /// the next `horizon` steps.
    pub fn frame(
        &self,
        i: usize,
        cloud_stride: usize,
        horizon: usize,
    ) -> Result<DebugFrame, ViewerError> {
        let mismatch = |message: String| ViewerError::Mismatch {
            path: self.path.clone(),
            message,
        };
        if i >= self.steps.len() {
            return Err(mismatch(format!(
                "step {i} is past the end ({} steps)",
                self.steps.len()
            )));
        }
        let step = &self.steps[i];
        let cameras = step_cameras(step).map_err(|m| mismatch(format!("step {i}: {m}")))?;
        let cloud = lift_cloud(&cameras, cloud_stride);
        let arms = step
            .arms
            .iter()
            .filter_map(|a| {
                let e = self.meta.arms.iter().position(|n| n == &a.arm)?;
                let s = self.arm_index[e];
                Some(pose_arm(
                    &self.station.arms[s],
                    &self.models[s],
                    &a.follower.position,
                ))
            })
            .collect();
        Ok(DebugFrame {
            frame: i as u64,
            time_s: self.time_s(i),
            instruction: self.meta.instruction.clone(),
            cameras,
            cloud,
            body_names: self.body_names.clone(),
            objects: Vec::new(),
            arms,
            prediction: None,
            recorded_future: self.recorded_future(i, horizon),
            action_error: None,
            alternatives: Vec::new(),
        })
    }

    /// The task objects' recorded poses at step `i` (the nearest `/sim/body_poses` within a
    /// control period); empty for an episode without body poses. Only a privileged-state
    /// policy reads them ([`DebugFrame::objects`]), so [`EpisodeSource::frame`] leaves them
    /// out: the first call reads the episode's body poses, a second pass over the file.
    pub fn object_poses(&self, i: usize) -> Result<Vec<Isometry3<f64>>, ViewerError> {
        let timeline = self.body_poses.get_or_init(|| {
            if self.body_names.is_empty() {
                return Ok(None);
            }
            BodyPoseTimeline::read(&self.path)
                .map(Some)
                .map_err(|e| e.to_string())
        });
        let timeline = match timeline {
            Ok(Some(t)) => t,
            Ok(None) => return Ok(Vec::new()),
            Err(e) => {
                return Err(ViewerError::Mismatch {
                    path: self.path.clone(),
                    message: e.clone(),
                });
            }
        };
        let max_gap_ns = (1e9 / self.meta.control_hz.max(1.0)) as u64;
        Ok(timeline
            .nearest(self.steps[i].stamp_ns, max_gap_ns)
            .map(task_object_poses)
            .unwrap_or_default())
    }

    /// Per episode arm, the end-effector poses and gripper openness of steps `i+1 ..= i+h`
    /// (fewer at the end of the episode), in the world frame.
    pub fn recorded_future(&self, i: usize, horizon: usize) -> Vec<Vec<EePathStep>> {
        self.recorded_path(i + 1, horizon)
    }

    /// Per episode arm, the end-effector pose and gripper openness at step `i`, held for
    /// `horizon` steps: the chunk of a policy that does not move, the baseline a learned
    /// chunk must beat.
    pub fn holding_still(&self, i: usize, horizon: usize) -> Vec<Vec<EePathStep>> {
        self.recorded_path(i, 1)
            .into_iter()
            .map(|now| now.first().map_or_else(Vec::new, |s| vec![*s; horizon]))
            .collect()
    }

    /// Per episode arm, the recorded steps `from .. from + count` (fewer at the end).
    fn recorded_path(&self, from: usize, count: usize) -> Vec<Vec<EePathStep>> {
        self.arm_index
            .iter()
            .enumerate()
            .map(|(e, &s)| {
                let cfg = &self.station.arms[s];
                let name = &self.meta.arms[e];
                self.steps
                    .iter()
                    .skip(from)
                    .take(count)
                    .filter_map(|step| {
                        let a = step.arms.iter().find(|a| &a.arm == name)?;
                        let q: [f64; 6] = std::array::from_fn(|j| a.follower.position[j]);
                        let t_base_ee: Isometry3<f64> =
                            a.ee_pose.unwrap_or_else(|| self.models[s].ee_pose(&q));
                        Some(EePathStep {
                            pose: cfg.t_base_arm * t_base_ee,
                            gripper_open: gripper_open(cfg, a.follower.position[6]),
                        })
                    })
                    .collect()
            })
            .collect()
    }
}
