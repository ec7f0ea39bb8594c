//! Exact 3D point tracks from recorded body poses: the simulator's ground truth for the scene
//! trajectory denoiser (what SpatialTrackerV2 pseudo-labels approximate on real videos).

use super::world::BodyPose;
use crate::station::frame::{BODY_NONE, RgbdFrame};
use crate::station::pinhole::CameraIntrinsics;
use nalgebra::{Isometry3, Point3};

/// A surface point attached to a body: the body id and the point in the body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyPoint {
    pub body: u16,
    pub p_body: Point3<f64>,
}

/// The surface point seen at pixel `(u, v)` of `frame`, taken from `t_base_cam` while the bodies
/// were at `poses`. `None` for background or invalid depth.
pub fn body_point_at_pixel(
    frame: &RgbdFrame,
    k: &CameraIntrinsics,
    t_base_cam: &Isometry3<f64>,
    poses: &[BodyPose],
    u: u32,
    v: u32,
) -> Option<BodyPoint> {
    let body = frame.body_id[(v * frame.width + u) as usize];
    if body == BODY_NONE {
        return None;
    }
    let z = frame.depth_m(u, v)?;
    let p_base = t_base_cam * k.unproject(u as f64, v as f64, z);
    let pose = poses.iter().find(|b| b.id == body)?;
    Some(BodyPoint {
        body,
        p_body: pose.pose.inverse_transform_point(&p_base),
    })
}

/// Where `point` is (base frame) when the bodies are at `poses`.
pub fn track(point: &BodyPoint, poses: &[BodyPose]) -> Option<Point3<f64>> {
    poses
        .iter()
        .find(|b| b.id == point.body)
        .map(|b| b.pose * point.p_body)
}
