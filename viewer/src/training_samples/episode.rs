//! The training samples of one episode: one per front-camera frame (every `frame_stride`-th),
//! observed at the control step where that frame first appears.

use std::path::Path;

use geomvla_model::error::ModelError;
use geomvla_model::lifting::{LiftedGrid, lift_anchors};
use geomvla_model::observation::Observation;
use geomvla_model::train::{Sample, SampleOrigin};
use geomvla_model::trajectory::TrackTarget;
use geomvla_recorder::episode::camera_frame_id;

use super::actions::ArmSeries;
use super::frames::camera_frames;
use super::patch_labels::step_patch_labels;
use super::{SampleOptions, TrackSource, data_error, npz_tracks, sim_tracks};
use crate::body_poses::BodyPoseTimeline;
use crate::body_poses::task_object_poses;
use crate::cloud::step_cameras;
use crate::episode_source::EpisodeSource;
use crate::error::ViewerError;
use crate::runtime::policy_input::camera_views;

/// The samples of the episode at `path` under `opts`, in frame order.
///
/// - Observation: the views `opts.views` of the step at which front frame `t` first appears
///   (depth in metres, intrinsics, `t_base_cam` from `/tf`), each arm's follower end-effector
///   pose (forward kinematics of the measured joints, station base frame) and gripper
///   openness, the episode's instruction.
/// - Action: per `opts.actions`, the follower's poses at steps `i+1 ..= i+H_a` or the
///   leader's at `i ..= i+H_a−1` (holding the last step past the end), grippers binarised
///   (see `ArmSeries::target`).
/// - Tracks: per `opts.tracks` ([`sim_tracks`], [`npz_tracks`]).
/// - Objects: with `opts.objects`, the task objects' poses nearest the front frame's stamp
///   (the privileged-state diagnostic).
/// - Patch labels: with `opts.patch_grid`, from the views' body-id images where the episode
///   has them, with object geometry where it has body poses ([`super::patch_labels`]).
///
/// A view without valid depth at a frame is kept as it is (the policy leaves it out of that
/// step, in training as at inference); a front frame without any gives fully masked tracks.
///
/// Every error names the file: a view or arm the episode lacks (listing what it has), missing
/// body ids or body poses for simulator tracks, a missing or malformed pseudo-label file.
pub fn episode_samples(path: &Path, opts: &SampleOptions) -> Result<Vec<Sample>, ViewerError> {
    opts.check(path)?;
    let source = EpisodeSource::open(path)?;
    let meta = source.meta();
    let err = |message: String| data_error(path, message);
    let have: Vec<&str> = meta.cameras.iter().map(|c| c.name.as_str()).collect();
    if let Some(v) = opts.views.iter().find(|v| !have.contains(&v.as_str())) {
        return Err(err(format!(
            "the model needs camera view `{v}`; the episode has [{}]",
            have.join(", ")
        )));
    }
    let arms = ArmSeries::new(&source, opts.arms, opts.actions).map_err(err)?;
    let front = &opts.views[0];
    let frames = camera_frames((0..source.len()).map(|i| source.step(i)), front);
    if frames.is_empty() {
        return Err(err(format!("camera `{front}` recorded no frames")));
    }
    // Simulator tracks need the body poses; patch labels use them where the episode has them.
    let timeline = match (&opts.tracks, opts.patch_grid) {
        _ if opts.objects => Some(BodyPoseTimeline::read(path)?),
        (TrackSource::Simulator, _) => Some(BodyPoseTimeline::read(path)?),
        (_, Some(_)) => BodyPoseTimeline::read(path).ok(),
        _ => None,
    };
    let tracks_from = match (&opts.tracks, &timeline) {
        (TrackSource::Simulator, Some(timeline)) => Tracks::Simulator(timeline),
        (TrackSource::SpatialTracker { dir }, _) => Tracks::Tracker(dir),
        _ => Tracks::None,
    };
    let max_gap_ns = (1e9 / meta.control_hz.max(1.0)) as u64;
    let episode = path.display().to_string();
    let mut samples = Vec::new();
    for t in (0..frames.len()).step_by(opts.frame_stride) {
        let i = frames[t].step;
        let at = |m: String| err(format!("front frame {t} (step {i}): {m}"));
        let step = source.step(i);
        let cameras = step_cameras(step).map_err(at)?;
        let views = camera_views(&cameras, &opts.views).map_err(at)?;
        let objects = match (&timeline, opts.objects) {
            (Some(timeline), true) => {
                let bodies = timeline
                    .nearest(frames[t].stamp_ns(), max_gap_ns)
                    .ok_or_else(|| at("no body poses within a control period".into()))?;
                task_object_poses(bodies)
            }
            _ => Vec::new(),
        };
        let observation = Observation {
            views,
            proprio: arms.proprio(i).map_err(at)?,
            instruction: meta.instruction.clone(),
            objects,
        };
        // `None`: the front frame has no valid depth, so its anchors have no 3D position.
        let anchors = || -> Result<Option<LiftedGrid>, ViewerError> {
            match lift_anchors(&observation.views[0], opts.anchor_grid) {
                Ok(a) => Ok(Some(a)),
                Err(ModelError::NoValidDepth { .. }) => Ok(None),
                Err(e) => Err(at(e.to_string())),
            }
        };
        let untracked = || TrackTarget::masked(opts.anchor_grid.pow(2), opts.track_horizon);
        let tracks = match &tracks_from {
            Tracks::None => None,
            Tracks::Simulator(timeline) => {
                let parent = step
                    .transform(&camera_frame_id(front))
                    .map(|tf| tf.parent.as_str());
                if parent != Some(timeline.frame()) {
                    return Err(at(format!(
                        "body poses are in frame `{}`, the `{front}` camera's `/tf` pose in \
                         frame `{}`",
                        timeline.frame(),
                        parent.unwrap_or("?")
                    )));
                }
                Some(match anchors()? {
                    Some(a) => {
                        sim_tracks::frame_tracks(path, &frames, t, &a, timeline, opts, max_gap_ns)?
                    }
                    None => untracked(),
                })
            }
            Tracks::Tracker(dir) => Some(match anchors()? {
                Some(a) => npz_tracks::frame_tracks(
                    dir,
                    path,
                    t,
                    &a,
                    &observation.views[0].t_base_cam,
                    opts.track_horizon,
                )?,
                None => untracked(),
            }),
        };
        let patch_labels = opts.patch_grid.and_then(|g| {
            step_patch_labels(step, &observation.views, g, timeline.as_ref(), max_gap_ns)
        });
        samples.push(Sample {
            origin: SampleOrigin {
                episode: episode.clone(),
                frame: t,
            },
            action: arms.target(i, opts.action_horizon),
            observation,
            tracks,
            patch_labels,
        });
    }
    Ok(samples)
}

/// Where the tracks of an episode's samples come from, once opened.
enum Tracks<'a> {
    None,
    Simulator(&'a BodyPoseTimeline),
    Tracker(&'a Path),
}
