//! The simulated cameras agree with the camera model, move with the gripper, are deterministic,
//! and the recorded body poses give exact point tracks.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::tracks::{body_point_at_pixel, track};
use geomvla_recorder::sim::world::OBJECT_BODY_BASE;
use geomvla_recorder::sim::{ObjectShape, SimWorld, StationCameras, Task, run_scripted};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::frame::BODY_NONE;
use nalgebra::Point3;

fn world(task: Task, seed: u64) -> SimWorld {
    SimWorld::new(StationConfig::builtin_sim().unwrap(), task.layout(seed))
}

fn camera_index(w: &SimWorld, name: &str) -> usize {
    w.station
        .cameras
        .iter()
        .position(|c| c.name == name)
        .unwrap()
}

#[test]
fn depth_on_a_block_face_unprojects_onto_the_face() {
    let w = world(Task::StackBlocks, 3);
    let mut cams = StationCameras::new(&w).unwrap();
    let block = w
        .objects
        .iter()
        .position(|o| o.name == "blue block")
        .unwrap();
    let id = OBJECT_BODY_BASE + block as u16;
    let ObjectShape::Block { half_extents: h } = w.objects[block].shape else {
        panic!()
    };
    for cam in ["front", "back", "wrist"] {
        let c = camera_index(&w, cam);
        let frame = cams.render(&w, c).unwrap();
        let k = &w.station.cameras[c].intrinsics;
        let t = w.camera_pose(c);
        let mut n = 0;
        for v in 0..frame.height {
            for u in 0..frame.width {
                if frame.body_id[(v * frame.width + u) as usize] != id {
                    continue;
                }
                let Some(z) = frame.depth_m(u, v) else {
                    continue;
                };
                let p = w.objects[block]
                    .pose
                    .inverse_transform_point(&(t * k.unproject(u as f64, v as f64, z)));
                // Distance to the box surface: the largest normalised coordinate is on a face.
                let off = (p.x.abs() - h[0])
                    .max(p.y.abs() - h[1])
                    .max(p.z.abs() - h[2]);
                assert!(off.abs() < 0.002, "{cam} ({u},{v}): {off} m off the face");
                n += 1;
            }
        }
        if cam != "wrist" {
            assert!(n > 50, "{cam} sees the block in {n} pixels");
        }
    }
}

#[test]
fn wrist_camera_moves_with_the_gripper() {
    let mut w = world(Task::StandBottle, 1);
    let c = camera_index(&w, "wrist");
    let mut cams = StationCameras::new(&w).unwrap();
    let before = cams.render(&w, c).unwrap();
    let (ee0, cam0) = (w.ee_pose(0), w.camera_pose(c));
    let mut target = w.arms[0].position;
    target[0] += 0.3;
    target[4] += 0.4;
    for _ in 0..150 {
        w.command(0, &target);
        w.step();
    }
    let (ee1, cam1) = (w.ee_pose(0), w.camera_pose(c));
    // The camera keeps its mount pose relative to the tool.
    let rel0 = ee0.inverse() * cam0;
    let rel1 = ee1.inverse() * cam1;
    assert!((rel0.translation.vector - rel1.translation.vector).norm() < 1e-9);
    assert!(rel0.rotation.angle_to(&rel1.rotation) < 1e-9);
    assert!((cam1.translation.vector - cam0.translation.vector).norm() > 0.05);
    let after = cams.render(&w, c).unwrap();
    assert_ne!(before.color, after.color);
    // Table pixels land on the table plane from both poses.
    for (frame, t) in [(&before, cam0), (&after, cam1)] {
        let k = &w.station.cameras[c].intrinsics;
        let mut n = 0;
        for i in (0..frame.body_id.len()).step_by(97) {
            if frame.body_id[i] != 1 {
                continue;
            }
            let (u, v) = (i as u32 % frame.width, i as u32 / frame.width);
            if let Some(z) = frame.depth_m(u, v) {
                let p = t * k.unproject(u as f64, v as f64, z);
                assert!(p.z.abs() < 0.002, "table point at z {}", p.z);
                n += 1;
            }
        }
        assert!(n > 10);
    }
}

#[test]
fn same_seed_same_bytes_different_seed_different_layout() {
    let station = StationConfig::builtin_sim().unwrap();
    let run = |seed: u64| {
        let mut last = None;
        run_scripted(&station, Task::PlaceBottles, seed, 120, |t| {
            if t.step == 120 {
                let mut cams = StationCameras::new(t.world).unwrap();
                last = Some((cams.render_all(t.world).unwrap(), t.world.body_poses()));
            }
        });
        last.unwrap()
    };
    let (a, pa) = run(5);
    let (b, pb) = run(5);
    assert_eq!(a, b, "frames differ for the same seed");
    assert_eq!(pa, pb);
    let (_, pc) = run(6);
    assert_ne!(pa, pc);
    for task in Task::ALL {
        assert_eq!(task.layout(11), task.layout(11));
        assert_ne!(task.layout(11), task.layout(12), "{task}");
    }
}

#[test]
fn recorded_body_poses_give_exact_point_tracks() {
    let station = StationConfig::builtin_sim().unwrap();
    let w0 = world(Task::StackBlocks, 2);
    let c = camera_index(&w0, "front");
    let mut cams = StationCameras::new(&w0).unwrap();
    let f0 = cams.render(&w0, c).unwrap();
    let poses0 = w0.body_poses();
    let red = OBJECT_BODY_BASE
        + w0.objects
            .iter()
            .position(|o| o.name == "red block")
            .unwrap() as u16;
    // A few pixels on the red block.
    let pixels: Vec<(u32, u32)> = (0..f0.body_id.len())
        .filter(|&i| f0.body_id[i] == red)
        .step_by(7)
        .map(|i| (i as u32 % f0.width, i as u32 / f0.width))
        .collect();
    assert!(!pixels.is_empty());
    let k = station.cameras[c].intrinsics;
    let points: Vec<_> = pixels
        .iter()
        .filter_map(|&(u, v)| body_point_at_pixel(&f0, &k, &w0.camera_pose(c), &poses0, u, v))
        .collect();
    let mut end = None;
    let out = run_scripted(&station, Task::StackBlocks, 2, 5000, |t| {
        end = Some(t.world.clone())
    });
    assert!(out.success);
    let w1 = end.unwrap();
    let f1 = cams.render(&w1, c).unwrap();
    let poses1 = w1.body_poses();
    let mut checked = 0;
    for p in &points {
        let q: Point3<f64> = track(p, &poses1).unwrap();
        // Where the tracked point projects in the final frame, the camera sees that surface.
        let q_cam = w1.camera_pose(c).inverse_transform_point(&q);
        let uv = k.project(&q_cam).unwrap();
        let (u, v) = (uv.x.round() as u32, uv.y.round() as u32);
        // Away from silhouette edges (pixel rounding), the camera never sees *through* the
        // tracked point: whatever it shows there is no farther.
        let id = |du: i32, dv: i32| {
            f1.body_id[((v as i32 + dv) as u32 * f1.width + (u as i32 + du) as u32) as usize]
        };
        let interior = (-1..=1).all(|du| (-1..=1).all(|dv| id(du, dv) == id(0, 0)));
        let z = f1.depth_m(u, v).unwrap();
        if interior {
            assert!(
                z < q_cam.z + 0.006,
                "depth {z} behind the tracked point {}",
                q_cam.z
            );
        }
        assert_ne!(f1.body_id[(v * f1.width + u) as usize], BODY_NONE);
        if f1.body_id[(v * f1.width + u) as usize] == red && (z - q_cam.z).abs() < 0.006 {
            checked += 1;
        }
    }
    assert!(
        checked * 3 > points.len(),
        "{checked} of {} tracked points visible",
        points.len()
    );
}
