//! Which simulated body each predicted anchor starts on, read from the cameras' body-id
//! images: the Debug screen picks trajectories by the object they start on.

use crate::debug_frame::{DebugFrame, PolicyFrame};
use geomvla_recorder::station::frame::BODY_NONE;
use nalgebra::Point3;

/// How far an anchor may lie from the surface a camera measured at its pixel (metres) and
/// still count as seen there.
const DEPTH_TOLERANCE_M: f64 = 0.01;

/// Per anchor of `prediction`, the body it starts on: the body id at its pixel in the first
/// camera of `frame` that has a body-id image and sees the anchor there (the depth measured at
/// that pixel within 1 cm of the anchor's); `None` where no camera does.
pub fn anchor_bodies(frame: &DebugFrame, prediction: &PolicyFrame) -> Vec<Option<u16>> {
    prediction
        .anchors
        .iter()
        .map(|a| {
            let p = Point3::new(a[0] as f64, a[1] as f64, a[2] as f64);
            frame.cameras.iter().find_map(|c| {
                let k = &c.intrinsics;
                let (w, h) = (k.width as usize, k.height as usize);
                if c.body_id.len() != w * h || c.depth_mm.len() != w * h {
                    return None;
                }
                let q = c.t_world_cam.inverse_transform_point(&p);
                let px = k.project(&q)?;
                let (u, v) = (px.x.round(), px.y.round());
                if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
                    return None;
                }
                let i = v as usize * w + u as usize;
                let measured = c.depth_mm[i] as f64 / 1000.0;
                let body = c.body_id[i];
                ((measured - q.z).abs() <= DEPTH_TOLERANCE_M && body != BODY_NONE).then_some(body)
            })
        })
        .collect()
}

/// The anchors with a trajectory that start on one named body.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyAnchors {
    pub body: u16,
    pub name: String,
    /// Anchor indices, ascending.
    pub anchors: Vec<usize>,
}

/// Every named body of `frame` that anchors with a trajectory start on, in body-id order.
pub fn anchors_by_body(frame: &DebugFrame, prediction: &PolicyFrame) -> Vec<BodyAnchors> {
    let bodies = anchor_bodies(frame, prediction);
    let mut out: Vec<BodyAnchors> = Vec::new();
    for (i, body) in bodies.into_iter().enumerate() {
        let Some(body) = body else { continue };
        if prediction.trajectories.get(i).is_none_or(|t| t.is_empty()) {
            continue;
        }
        let Some((_, name)) = frame.body_names.iter().find(|(id, _)| *id == body) else {
            continue;
        };
        match out.iter_mut().find(|g| g.body == body) {
            Some(g) => g.anchors.push(i),
            None => out.push(BodyAnchors {
                body,
                name: name.clone(),
                anchors: vec![i],
            }),
        }
    }
    out.sort_by_key(|g| g.body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::debug_frame::CameraFrame;
    use geomvla_recorder::station::pinhole::CameraIntrinsics;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A camera looking straight down from 1 m at a floor: body 7 on the left half of the
    /// image, body 9 on the right, nothing in the top-left corner.
    fn frame() -> DebugFrame {
        let (w, h) = (40u32, 30u32);
        let k = CameraIntrinsics::centred(w, h, 40.0, 0.1, 3.0);
        let body_id = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                match (u < w / 2, u < 4 && v < 4) {
                    (_, true) => BODY_NONE,
                    (true, false) => 7,
                    (false, false) => 9,
                }
            })
            .collect();
        DebugFrame {
            cameras: vec![CameraFrame {
                name: "front".into(),
                intrinsics: k,
                t_world_cam: Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, 1.0),
                    UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
                ),
                rgb: vec![0; (w * h * 3) as usize],
                depth_mm: vec![1000; (w * h) as usize],
                body_id,
            }],
            body_names: vec![(7, "red_block".into()), (9, "table".into())],
            ..DebugFrame::default()
        }
    }

    /// The world point that pixel `(u, v)` shows at depth `z`.
    fn at(f: &DebugFrame, u: f64, v: f64, z: f64) -> [f32; 3] {
        let c = &f.cameras[0];
        let p = c.t_world_cam * c.intrinsics.unproject(u, v, z);
        [p.x as f32, p.y as f32, p.z as f32]
    }

    #[test]
    fn anchors_take_the_body_their_pixel_shows_where_the_depth_agrees() {
        let f = frame();
        let anchors = vec![
            at(&f, 5.0, 20.0, 1.0),   // left: body 7
            at(&f, 30.0, 10.0, 1.0),  // right: body 9
            at(&f, 30.0, 10.0, 0.9),  // 10 cm in front of the floor: not what the pixel shows
            at(&f, 1.0, 1.0, 1.0),    // no body
            at(&f, 10.0, 12.0, 1.0),  // body 7, but no trajectory
            at(&f, 8.0, 25.0, 1.004), // body 7 (within the tolerance)
            [5.0, 5.0, 0.0],          // out of view
        ];
        let mut trajectories = vec![vec![[0.0f32; 3]; 2]; anchors.len()];
        trajectories[4].clear();
        let p = PolicyFrame {
            anchors,
            trajectories,
            ..PolicyFrame::default()
        };
        assert_eq!(
            anchor_bodies(&f, &p),
            [Some(7), Some(9), None, None, Some(7), Some(7), None]
        );
        assert_eq!(
            anchors_by_body(&f, &p),
            [
                BodyAnchors {
                    body: 7,
                    name: "red_block".into(),
                    anchors: vec![0, 5]
                },
                BodyAnchors {
                    body: 9,
                    name: "table".into(),
                    anchors: vec![1]
                }
            ]
        );
        // Cameras without body-id images (a real station) name nothing.
        let mut real = f.clone();
        real.cameras[0].body_id.clear();
        assert!(anchors_by_body(&real, &p).is_empty());
    }
}
