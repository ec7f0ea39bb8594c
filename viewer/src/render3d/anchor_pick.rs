//! Which anchor the pointer is on in a 3D view, to question its predicted trajectory.

use super::VirtualCamera;
use crate::debug_frame::PolicyFrame;
use nalgebra::{Point3, Vector3};

/// The anchor with a trajectory whose projection into a `width × height` view through
/// `camera` is nearest `pointer` (view pixels), if within `radius` pixels.
pub fn anchor_at(
    prediction: &PolicyFrame,
    camera: &VirtualCamera,
    width: u32,
    height: u32,
    pointer: [f64; 2],
    radius: f64,
) -> Option<usize> {
    prediction
        .anchors
        .iter()
        .enumerate()
        .filter(|(i, _)| {
            prediction
                .trajectories
                .get(*i)
                .is_some_and(|t| !t.is_empty())
        })
        .filter_map(|(i, a)| {
            let p = Point3::new(a[0] as f64, a[1] as f64, a[2] as f64);
            let s = camera.project(&p, width, height)?;
            let d = ((s[0] - pointer[0]).powi(2) + (s[1] - pointer[1]).powi(2)).sqrt();
            (d <= radius).then_some((i, d))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// An anchor's predicted trajectory summed up: where it starts, where it ends, how far.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnchorMotion {
    pub start: [f32; 3],
    pub end: [f32; 3],
    /// Distance from start to end, metres.
    pub displacement_m: f64,
}

/// The motion of anchor `i`, when it has a trajectory.
pub fn anchor_motion(prediction: &PolicyFrame, i: usize) -> Option<AnchorMotion> {
    let t = prediction.trajectories.get(i)?;
    let (start, end) = (*t.first()?, *t.last()?);
    Some(AnchorMotion {
        start,
        end,
        displacement_m: (Vector3::from(end) - Vector3::from(start)).norm() as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render3d::OrbitCamera;

    #[test]
    fn the_pointer_picks_the_nearest_projected_anchor_with_a_trajectory() {
        let camera = OrbitCamera::station_default().camera();
        let prediction = PolicyFrame {
            anchors: vec![[0.3, 0.0, 0.0], [0.3, 0.05, 0.0], [0.3, -0.05, 0.0]],
            // The third has no trajectory (no valid depth): it is never picked.
            trajectories: vec![
                vec![[0.3, 0.0, 0.0], [0.3, 0.0, 0.1]],
                vec![[0.3, 0.05, 0.0], [0.33, 0.09, 0.0]],
                Vec::new(),
            ],
            ..PolicyFrame::default()
        };
        let (w, h) = (800, 600);
        let at = |i: usize| {
            let a = prediction.anchors[i];
            camera
                .project(&Point3::new(a[0] as f64, a[1] as f64, a[2] as f64), w, h)
                .unwrap()
        };
        let p1 = at(1);
        assert_eq!(
            anchor_at(&prediction, &camera, w, h, [p1[0] + 2.0, p1[1]], 8.0),
            Some(1)
        );
        assert_eq!(anchor_at(&prediction, &camera, w, h, at(0), 8.0), Some(0));
        assert_eq!(anchor_at(&prediction, &camera, w, h, at(2), 1.0), None);
        assert_eq!(
            anchor_at(&prediction, &camera, w, h, [-50.0, -50.0], 8.0),
            None
        );
        let m = anchor_motion(&prediction, 1).unwrap();
        assert_eq!((m.start, m.end), ([0.3, 0.05, 0.0], [0.33, 0.09, 0.0]));
        assert!((m.displacement_m - 0.05).abs() < 1e-6);
        assert_eq!(anchor_motion(&prediction, 2), None);
    }
}
