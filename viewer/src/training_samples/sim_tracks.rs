//! Exact anchor tracks from the simulator: each front-view anchor rides on the body its pixel
//! shows (body-id image), moved by that body's recorded poses (`/sim/body_poses`).
//!
//! Frames and times: the recorder writes `/sim/body_poses` at every control tick in frame
//! `base` (the station base frame, the parent of the cameras' `/tf` transforms, so the same
//! frame as `t_base_cam` and the end-effector poses); [`episode_samples`] checks that the
//! message frame equals the front camera's `/tf` parent. Simulated camera frames are stamped
//! with the tick whose world they show, so the body poses nearest in time to a frame are the
//! ones it was rendered from (a gap of more than one control period counts as no pose).
//!
//! [`episode_samples`]: super::episode_samples

use std::path::Path;

use geomvla_model::lifting::LiftedGrid;
use geomvla_model::trajectory::TrackTarget;
use geomvla_recorder::sim::BodyPose;
use geomvla_recorder::sim::tracks::{BodyPoint, track};
use geomvla_recorder::station::frame::BODY_NONE;
use nalgebra::Point3;

use super::frames::CameraFrameAt;
use super::{SampleOptions, data_error};
use crate::body_poses::BodyPoseTimeline;
use crate::error::ViewerError;

/// The tracks of `anchors` (lifted from a front frame of `width × height` pixels whose body-id
/// image is `body_id`) with the bodies at `now` at that frame and at `future[k − 1]` at future
/// step `k` (`None`: past the episode's end or no poses then).
///
/// Anchor `i` rides on the body at the nearest integer pixel of its centre; its position at
/// step `k` is `q_k = T_frame_body(k) · T_frame_body(0)⁻¹ · q_0`. Increments are
/// `q_k − q_{k−1}`; the mask is 0 (and the increment 0) where the anchor has no valid depth,
/// shows no body ([`BODY_NONE`]) or a body without a pose, or a step's poses (or the
/// previous step's) are missing.
pub fn body_tracks(
    anchors: &LiftedGrid,
    body_id: &[u16],
    width: u32,
    height: u32,
    now: Option<&[BodyPose]>,
    future: &[Option<&[BodyPose]>],
) -> TrackTarget {
    let n = anchors.positions.len();
    let h = future.len();
    let mut increments = vec![[0.0f32; 3]; n * h];
    let mut mask = vec![0.0f32; n * h];
    let (w, ht) = (width as usize, height as usize);
    for a in 0..n {
        if !anchors.valid.get(a).copied().unwrap_or(false) || w == 0 || ht == 0 {
            continue;
        }
        let Some(px) = anchors.pixels.get(a) else {
            continue;
        };
        let x = (px[0].round().max(0.0) as usize).min(w - 1);
        let y = (px[1].round().max(0.0) as usize).min(ht - 1);
        let body = match body_id.get(y * w + x) {
            Some(&b) if b != BODY_NONE => b,
            _ => continue,
        };
        let Some(pose0) = now.and_then(|p| p.iter().find(|b| b.id == body)) else {
            continue;
        };
        let q0 = Point3::from(anchors.positions[a].map(f64::from));
        let point = BodyPoint {
            body,
            p_body: pose0.pose.inverse_transform_point(&q0),
        };
        let mut prev = Some(q0);
        for (k, poses) in future.iter().enumerate() {
            let q = poses.and_then(|p| track(&point, p));
            if let (Some(p), Some(q)) = (prev, q) {
                let d = q - p;
                increments[a * h + k] = [d.x as f32, d.y as f32, d.z as f32];
                mask[a * h + k] = 1.0;
            }
            prev = q;
        }
    }
    TrackTarget {
        anchors: n,
        horizon: h,
        increments,
        mask,
    }
}

/// The simulator tracks of front frame `t` of `frames`: `opts.track_horizon` steps, future step
/// `k` being front frame `t + k·opts.track_stride`. A frame without a body-id image is an error
/// naming the episode.
pub(super) fn frame_tracks(
    path: &Path,
    frames: &[CameraFrameAt],
    t: usize,
    anchors: &LiftedGrid,
    timeline: &BodyPoseTimeline,
    opts: &SampleOptions,
    max_gap_ns: u64,
) -> Result<TrackTarget, ViewerError> {
    let front = &frames[t].frame.frame;
    if front.body_id.len() != front.width as usize * front.height as usize {
        return Err(data_error(
            path,
            format!(
                "front frame {t}: camera `{}` has {} body ids for {}×{} pixels (simulator \
                 tracks need the body-id images of the simulated cameras)",
                front.camera,
                front.body_id.len(),
                front.width,
                front.height
            ),
        ));
    }
    let now = timeline.nearest(front.stamp_ns, max_gap_ns);
    let future: Vec<Option<&[BodyPose]>> = (1..=opts.track_horizon)
        .map(|k| {
            let f = frames.get(t + k * opts.track_stride)?;
            timeline.nearest(f.stamp_ns(), max_gap_ns)
        })
        .collect();
    Ok(body_tracks(
        anchors,
        &front.body_id,
        front.width,
        front.height,
        now,
        &future,
    ))
}
