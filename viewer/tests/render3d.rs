//! The wgpu renderer against the CPU camera math: points land on the pixel they project to,
//! trajectory strips are drawn along their projection, rendering is deterministic.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::debug_frame::{DebugFrame, PolicyFrame};
use geomvla_viewer::render3d::renderer::BACKGROUND;
use geomvla_viewer::render3d::scene::{PointBatch, Vertex, future_color};
use geomvla_viewer::render3d::sim_frame::scripted_frame;
use geomvla_viewer::render3d::{
    Gpu, Layers, OffscreenRenderer, OrbitCamera, Scene3d, VirtualCamera,
};
use nalgebra::Point3;

const W: u32 = 320;
const H: u32 = 240;

fn renderer() -> OffscreenRenderer {
    OffscreenRenderer::new(Gpu::headless().expect("a wgpu adapter (lavapipe)"), W, H)
}

fn is_background(p: &image::Rgba<u8>) -> bool {
    p.0[..3] == BACKGROUND
}

fn camera() -> VirtualCamera {
    OrbitCamera::new(Point3::new(0.3, 0.0, 0.1), 2.2, 0.5, 1.2).camera()
}

#[test]
fn a_point_lands_on_the_pixel_it_projects_to() {
    let mut r = renderer();
    let cam = camera();
    for world in [[0.3, 0.0, 0.1], [0.45, 0.12, 0.03], [0.1, -0.2, 0.25]] {
        let scene = Scene3d {
            points: vec![PointBatch {
                size_px: 3.0,
                points: vec![Vertex {
                    position: world.map(|c| c as f32),
                    color: [255, 255, 255, 255],
                }],
            }],
            ..Default::default()
        };
        let img = r.render(&scene, &cam).unwrap();
        let lit: Vec<(u32, u32)> = img
            .enumerate_pixels()
            .filter(|(_, _, p)| !is_background(p))
            .map(|(x, y, _)| (x, y))
            .collect();
        assert_eq!(lit.len(), 9, "a 3 px point covers 3 × 3 pixels: {lit:?}");
        let [u, v] = cam.project(&Point3::from(world), W, H).unwrap();
        let cx = lit.iter().map(|p| p.0 as f64 + 0.5).sum::<f64>() / 9.0;
        let cy = lit.iter().map(|p| p.1 as f64 + 0.5).sum::<f64>() / 9.0;
        assert!(
            (cx - u).abs() <= 0.5 && (cy - v).abs() <= 0.5,
            "{world:?}: drawn at ({cx}, {cy}), projects to ({u}, {v})"
        );
    }
}

#[test]
fn a_trajectory_strip_is_drawn_where_its_points_project() {
    let traj: Vec<[f32; 3]> = (0..=4)
        .map(|k| {
            [
                0.2 + 0.05 * k as f32,
                -0.1 + 0.04 * k as f32,
                0.05 + 0.02 * k as f32,
            ]
        })
        .collect();
    let frame = DebugFrame {
        prediction: Some(PolicyFrame {
            trajectories: vec![traj.clone()],
            ..Default::default()
        }),
        ..Default::default()
    };
    let layers = Layers {
        trajectories: true,
        ..all_off()
    };
    let scene = Scene3d::from_frame(&frame, &layers);
    let cam = camera();
    let img = renderer().render(&scene, &cam).unwrap();
    // Along every segment, the pixel it projects to (or a neighbour, for the line's
    // rasterisation rule) has that segment's future-time colour.
    for (k, w) in traj.windows(2).enumerate() {
        let want = future_color(k + 1, 4);
        for t in [0.25, 0.5, 0.75] {
            let p = Point3::from(std::array::from_fn::<f64, 3, _>(|j| {
                w[0][j] as f64 * (1.0 - t) + w[1][j] as f64 * t
            }));
            let [u, v] = cam.project(&p, W, H).unwrap();
            let hit = (-1..=1).any(|dy| {
                (-1..=1).any(|dx| {
                    let (x, y) = (u as i64 + dx, v as i64 + dy);
                    let px = img.get_pixel(x as u32, y as u32);
                    px.0[..3].iter().zip(want).all(|(a, b)| a.abs_diff(b) <= 1)
                })
            });
            assert!(
                hit,
                "segment {k} at t={t}: nothing of colour {want:?} near ({u}, {v})"
            );
        }
    }
    // Nothing is drawn far from the strip.
    let lit = img.pixels().filter(|p| !is_background(p)).count();
    assert!(
        lit > 15 && lit < 400,
        "{lit} pixels drawn for a 5-point strip"
    );
}

fn all_off() -> Layers {
    Layers {
        cloud: false,
        tokens: false,
        anchors: false,
        trajectories: false,
        actions: false,
        recorded: false,
        robot: false,
        grid: false,
        frustums: false,
        ee_axes: false,
    }
}

#[test]
fn sim_frame_renders_robot_and_cloud_deterministically() {
    let station = StationConfig::builtin_sim().unwrap();
    let frame = scripted_frame(&station, Task::StackBlocks, 3, 40, 4).unwrap();
    assert!(frame.cloud.len() > 10_000, "{} points", frame.cloud.len());
    let cam = camera();
    let mut r = renderer();
    let scene = Scene3d::from_frame(&frame, &Layers::default());
    let a = r.render(&scene, &cam).unwrap();
    let b = r.render(&scene, &cam).unwrap();
    let c = renderer().render(&scene, &cam).unwrap();
    assert!(a == b && a == c, "same input, same bytes");

    // The robot alone: the centre of a link's box visual shows robot, not background.
    let robot = Scene3d::from_frame(
        &frame,
        &Layers {
            robot: true,
            ..all_off()
        },
    );
    let img = r.render(&robot, &cam).unwrap();
    let arm = &frame.arms[0];
    let mut checked = 0;
    for (link, pose) in arm.model.links.iter().zip(&arm.link_poses) {
        for v in link.visuals.iter().filter(|v| {
            matches!(v.shape, geomvla_recorder::station::kinematics::Shape::Box { half_extents } if half_extents.min() > 0.015)
        }) {
            let centre = Point3::from((pose * v.origin).translation.vector);
            let [u, y] = cam.project(&centre, W, H).unwrap();
            let px = img.get_pixel(u as u32, y as u32);
            assert!(!is_background(px), "{} at ({u}, {y}) is background", link.name);
            checked += 1;
        }
    }
    assert!(checked > 0);
    // With every layer off nothing is drawn.
    let empty = r
        .render(&Scene3d::from_frame(&frame, &all_off()), &cam)
        .unwrap();
    assert!(empty.pixels().all(is_background));
}

#[test]
fn other_seeds_add_their_chunks_and_another_instruction_its_trajectories_too() {
    use geomvla_viewer::debug_frame::{AlternativePrediction, EePathStep};
    use geomvla_viewer::render3d::scene::{
        OTHER_INSTRUCTION_COLOR, RESAMPLED_COLOR, SECOND_CHECKPOINT_COLOR,
    };
    let prediction = |x: f64| PolicyFrame {
        trajectories: vec![vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]],
        actions: vec![
            (0..4)
                .map(|k| EePathStep {
                    pose: nalgebra::Isometry3::translation(x, 0.01 * k as f64, 0.1),
                    gripper_open: 1.0,
                })
                .collect(),
        ],
        ..Default::default()
    };
    let alternative = |x, instruction: Option<&str>| AlternativePrediction {
        seed: 7,
        instruction: instruction.map(str::to_string),
        checkpoint: None,
        prediction: prediction(x),
    };
    let layers = Layers {
        trajectories: true,
        actions: true,
        ..all_off()
    };
    let lines_of = |frame: &DebugFrame, rgb: [u8; 3]| {
        Scene3d::from_frame(frame, &layers)
            .lines
            .iter()
            .filter(|v| v.color[..3] == rgb)
            .count()
    };
    let mut frame = DebugFrame {
        prediction: Some(prediction(0.0)),
        ..Default::default()
    };
    let alone = Scene3d::from_frame(&frame, &layers).lines.len();
    let chunk_lines = alone - 2 * 2; // the trajectory's two segments, two vertices each
    assert_eq!(lines_of(&frame, RESAMPLED_COLOR), 0);
    frame.alternatives = vec![alternative(0.05, None), alternative(0.1, None)];
    assert_eq!(lines_of(&frame, RESAMPLED_COLOR), 2 * 3 * 2);
    assert_eq!(
        Scene3d::from_frame(&frame, &layers).lines.len(),
        alone + 2 * chunk_lines
    );
    frame
        .alternatives
        .push(alternative(0.2, Some("stack the blue block")));
    assert_eq!(lines_of(&frame, OTHER_INSTRUCTION_COLOR), 2 * 2 + 3 * 2);
    // A second checkpoint's prediction: its trajectories and chunk, in its own colour.
    let mut second = alternative(0.3, None);
    second.checkpoint = Some("runs/wo".into());
    frame.alternatives.push(second);
    assert_eq!(lines_of(&frame, SECOND_CHECKPOINT_COLOR), 2 * 2 + 3 * 2);
    // With the trajectories layer off, only the chunks remain.
    let chunks_only = Layers {
        actions: true,
        ..all_off()
    };
    let n = Scene3d::from_frame(&frame, &chunks_only).lines.len();
    assert_eq!(n, 5 * chunk_lines);
}
