//! The tracks of training samples: simulator tracks follow the recorded body poses, masks drop
//! what cannot be tracked, and SpatialTrackerV2 pseudo-labels land in the base frame (bad
//! label files are named); and the patch labels the semantic stage learns from, read from the
//! same body-id images.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod fixture;
mod training_samples_common;

use std::path::Path;

use candle_core::{Device, Tensor};
use fixture::*;
use geomvla_model::lifting::{lift_anchors, project};
use geomvla_model::observation::CameraView;
use geomvla_model::semantic::{PatchClass, SEMANTIC_CLASSES};
use geomvla_recorder::sim::BodyPose;
use geomvla_recorder::sim::world::{OBJECT_BODY_BASE, TABLE_BODY_ID};
use geomvla_recorder::station::CameraMount;
use geomvla_recorder::station::frame::BODY_NONE;
use geomvla_viewer::training_samples::npz_tracks::{label_path, read_labels, tracker_tracks};
use geomvla_viewer::training_samples::sim_tracks::body_tracks;
use geomvla_viewer::training_samples::*;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use training_samples_common::{
    FRAME_STRIDE, TRACK_HORIZON, TRACK_STRIDE, episode, options, recorded, sim_samples,
};

fn p3(v: [f32; 3]) -> Point3<f64> {
    Point3::new(v[0] as f64, v[1] as f64, v[2] as f64)
}

#[test]
fn simulator_tracks_follow_the_recorded_body_poses() {
    let samples = sim_samples();
    let rec = recorded();
    let frames = rec.front.len();
    assert_eq!(samples.len(), frames.div_ceil(FRAME_STRIDE));
    let (mut moving, mut table, mut checked) = (0, 0, 0);
    for (s, sample) in samples.iter().enumerate() {
        let t = sample.origin.frame;
        assert_eq!(t, s * FRAME_STRIDE);
        assert_eq!(sample.origin.episode, episode().display().to_string());
        let tracks = sample.tracks.as_ref().unwrap();
        tracks.validate().unwrap();
        assert_eq!((tracks.anchors, tracks.horizon), (400, TRACK_HORIZON));
        let front = &sample.observation.views[0];
        assert_eq!(front.name, "front");
        let anchors = lift_anchors(front, 20).unwrap();
        let frame = &rec.steps[rec.front[t]]
            .frames
            .iter()
            .find(|f| f.frame.camera == "front")
            .unwrap()
            .frame;
        for a in 0..400 {
            let [u, v] = anchors.pixels[a];
            let (x, y) = (u.round() as usize, v.round() as usize);
            let body = frame.body_id[y * frame.width as usize + x];
            let row = &tracks.mask[a * TRACK_HORIZON..(a + 1) * TRACK_HORIZON];
            if !anchors.valid[a] || body == BODY_NONE {
                assert!(row.iter().all(|&m| m == 0.0), "anchor {a} at frame {t}");
                continue;
            }
            let q0 = p3(anchors.positions[a]);
            let t0 = rec.body_pose(t, body);
            let mut q = q0;
            let mut moved = 0.0f64;
            for k in 1..=TRACK_HORIZON {
                let e = a * TRACK_HORIZON + k - 1;
                let d = tracks.increments[e];
                if t + k * TRACK_STRIDE >= frames {
                    assert_eq!((tracks.mask[e], d), (0.0, [0.0; 3]), "past the end");
                    continue;
                }
                assert_eq!(tracks.mask[e], 1.0, "anchor {a} frame {t} step {k}");
                q += Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
                let expected = rec.body_pose(t + k * TRACK_STRIDE, body) * t0.inverse() * q0;
                assert!(
                    (q - expected).norm() < 1e-5,
                    "anchor {a} (body {body}) frame {t} step {k}: {q} vs {expected}"
                );
                moved = moved.max((expected - q0).norm());
                checked += 1;
            }
            if body == TABLE_BODY_ID {
                assert!(moved < 1e-9, "a table anchor moved {moved} m");
                table += 1;
            } else if moved > 1e-3 {
                moving += 1;
            }
        }
    }
    assert!(checked > 1000, "only {checked} track steps checked");
    assert!(table > 100, "only {table} table anchors");
    assert!(moving > 0, "no anchor moved");
}

/// A `w×h` front view at 1 m depth looking along the base x axis, invalid depth in the left
/// `invalid_cols` columns.
fn flat_view(w: u32, h: u32, invalid_cols: u32) -> CameraView {
    let depth_m = (0..w * h)
        .map(|i| if i % w < invalid_cols { 0.0 } else { 1.0 })
        .collect();
    CameraView {
        name: "front".into(),
        width: w,
        height: h,
        rgb: vec![0; (3 * w * h) as usize],
        depth_m,
        fx: 10.0,
        fy: 10.0,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        t_base_cam: Isometry3::translation(0.1, 0.2, 0.3),
    }
}

#[test]
fn anchors_without_depth_body_or_pose_are_masked() {
    // 4×4 anchors over 8×8 pixels: columns 0..1 of the grid have no depth.
    let view = flat_view(8, 8, 4);
    let anchors = lift_anchors(&view, 4).unwrap();
    assert_eq!(anchors.valid.iter().filter(|v| !**v).count(), 8);
    // Body 5 everywhere but pixel (5, 1) (anchor row 0, col 2: background) and the bottom-right
    // cell (body 6, which has no pose).
    let mut body_id = vec![5u16; 64];
    body_id[8 + 5] = BODY_NONE;
    body_id[7 * 8 + 7] = 6;
    let at = |x: f64| {
        vec![BodyPose {
            id: 5,
            name: "block".into(),
            pose: Isometry3::translation(x, 0.0, 0.0),
        }]
    };
    let now = at(0.5);
    let (f1, f3) = (at(0.51), at(0.53));
    let future = [Some(f1.as_slice()), None, Some(f3.as_slice())];
    let tr = body_tracks(&anchors, &body_id, 8, 8, Some(&now), &future);
    tr.validate().unwrap();
    assert_eq!((tr.anchors, tr.horizon), (16, 3));
    for a in 0..16 {
        let m = &tr.mask[a * 3..a * 3 + 3];
        let (row, col) = (a / 4, a % 4);
        if col < 2 || (row, col) == (0, 2) || (row, col) == (3, 3) {
            assert_eq!(m, [0.0; 3], "anchor {a}");
            continue;
        }
        // Step 2 has no poses, and step 3 no previous position.
        assert_eq!(m, [1.0, 0.0, 0.0], "anchor {a}");
        let d = tr.increments[a * 3];
        assert!(
            (d[0] - 0.01).abs() < 1e-6 && d[1] == 0.0 && d[2] == 0.0,
            "{d:?}"
        );
    }
    // Without poses at the frame itself nothing is tracked.
    let none = body_tracks(&anchors, &body_id, 8, 8, None, &future);
    assert_eq!(none.valid_count(), 0);
}

/// Writes pseudo-labels: `coords` (T, N, 3) f32, `visibs` (T, N, 1) u8, `confs` (T, N) f64.
fn write_labels(path: &Path, coords: &[[f32; 3]], visibs: &[u8], confs: &[f64], t: usize) {
    let n = visibs.len() / t;
    let cpu = &Device::Cpu;
    let flat: Vec<f32> = coords.iter().flatten().copied().collect();
    let coords = Tensor::from_vec(flat, (t, n, 3), cpu).unwrap();
    let visibs = Tensor::from_vec(visibs.to_vec(), (t, n, 1), cpu).unwrap();
    let confs = Tensor::from_vec(confs.to_vec(), (t, n), cpu).unwrap();
    let extr = Tensor::zeros((t, 4, 4), candle_core::DType::F32, cpu).unwrap();
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    Tensor::write_npz(
        &[
            ("coords", &coords),
            ("visibs", &visibs),
            ("confs", &confs),
            ("extrinsics", &extr),
        ],
        path,
    )
    .unwrap();
}

#[test]
fn spatial_tracker_labels_land_in_the_base_frame() {
    let dir = tempfile::tempdir().unwrap();
    // A camera at (1, 0, 1) looking straight down: optical z → base −z, x → base −y, y → −x.
    let t_base_cam = Isometry3::from_parts(
        Translation3::new(1.0, 0.0, 1.0),
        UnitQuaternion::from_basis_unchecked(&[
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::new(-1.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, -1.0),
        ]),
    );
    // N = 4 points over T = 4 rows (one more than the 2 steps used); point 0 sinks along the
    // optical axis, point 1 moves along optical x, point 2 is hidden at row 1, point 3 has
    // confidence 0.01 at row 2.
    let (t, n) = (4, 4);
    let mut coords = Vec::new();
    let (mut visibs, mut confs) = (vec![1u8; t * n], vec![0.9f64; t * n]);
    for r in 0..t {
        let r = r as f32;
        coords.extend([
            [0.0, 0.0, 0.5 + 0.1 * r],
            [0.2 * r, 0.0, 0.5],
            [0.0, 0.1 * r, 0.5],
            [0.0, 0.0, 0.5 - 0.05 * r],
        ]);
    }
    visibs[n + 2] = 0;
    confs[2 * n + 3] = 0.01;
    let path = dir.path().join("labels.npz");
    write_labels(&path, &coords, &visibs, &confs, t);
    let labels = read_labels(&path, n, 2).unwrap();
    let tr = tracker_tracks(&labels, &t_base_cam, &[true; 4]);
    tr.validate().unwrap();
    assert_eq!((tr.anchors, tr.horizon), (4, 2));
    // Point 0 at row k is at base (1, 0, 0.5 − 0.1 k): it starts at (1, 0, 0.5).
    let start = t_base_cam * Point3::new(0.0, 0.0, 0.5);
    assert!((start - Point3::new(1.0, 0.0, 0.5)).norm() < 1e-12);
    let sum = |a: usize, k: usize| {
        (0..k).fold(start.coords, |acc, j| {
            let d = tr.increments[a * 2 + j];
            acc + Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64)
        })
    };
    assert!((sum(0, 2) - Vector3::new(1.0, 0.0, 0.3)).norm() < 1e-6);
    let d1 = tr.increments[2];
    assert!((Vector3::new(d1[0], d1[1], d1[2]) - Vector3::new(0.0, -0.2, 0.0)).norm() < 1e-6);
    assert_eq!(tr.mask, [1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
    // Anchors without depth are masked whatever the tracker says.
    let tr = tracker_tracks(&labels, &t_base_cam, &[false, true, true, true]);
    assert_eq!(&tr.mask[..2], [0.0, 0.0]);

    // Too few rows, the wrong anchor count, a truncated file and a missing one are named.
    let name = path.display().to_string();
    for (points, horizon, what) in [(4, 4, "coords"), (9, 2, "coords")] {
        let e = read_labels(&path, points, horizon).unwrap_err().to_string();
        assert!(e.contains(&name) && e.contains(what), "{e}");
    }
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.npz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_labels(&cut, n, 2).unwrap_err().to_string();
    assert!(e.contains(&cut.display().to_string()), "{e}");
    let e = read_labels(&dir.path().join("none.npz"), n, 2)
        .unwrap_err()
        .to_string();
    assert!(e.contains("none.npz"), "{e}");
}

#[test]
fn episode_pseudo_labels_are_mapped_with_the_front_camera() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recorded();
    let station = small_station();
    let front = station.cameras.iter().find(|c| c.name == "front").unwrap();
    let CameraMount::Base(t_base_front) = front.mount else {
        panic!("the front camera is fixed");
    };
    let stride = 25;
    let mut opts = options(TrackSource::SpatialTracker {
        dir: dir.path().to_path_buf(),
    });
    opts.frame_stride = stride;
    // Every anchor moves 1 cm along the optical z axis per step; anchor 7 is hidden at row 1.
    let (t, n) = (TRACK_HORIZON + 1, 400);
    let coords: Vec<[f32; 3]> = (0..t * n)
        .map(|i| [0.0, 0.0, 0.5 + 0.01 * (i / n) as f32])
        .collect();
    let mut visibs = vec![1u8; t * n];
    visibs[n + 7] = 0;
    let frames: Vec<usize> = (0..rec.front.len()).step_by(stride).collect();
    for &f in &frames {
        write_labels(
            &label_path(dir.path(), episode(), f),
            &coords,
            &visibs,
            &vec![1.0; t * n],
            t,
        );
    }
    let samples = episode_samples(episode(), &opts).unwrap();
    assert_eq!(samples.len(), frames.len());
    let step = t_base_front.rotation * Vector3::new(0.0, 0.0, 0.01);
    for s in &samples {
        let tr = s.tracks.as_ref().unwrap();
        let anchors = lift_anchors(&s.observation.views[0], 20).unwrap();
        for a in 0..n {
            for k in 0..TRACK_HORIZON {
                let e = a * TRACK_HORIZON + k;
                let expected = anchors.valid[a] && !(a == 7 && k < 2);
                assert_eq!(tr.mask[e] == 1.0, expected, "anchor {a} step {k}");
                if expected {
                    let d = tr.increments[e];
                    let d = Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
                    assert!((d - step).norm() < 1e-6, "{d} vs {step}");
                }
            }
        }
    }
    // A missing label file is named.
    std::fs::remove_file(label_path(dir.path(), episode(), frames[1])).unwrap();
    let e = episode_samples(episode(), &opts).unwrap_err().to_string();
    assert!(e.contains("frame_000025_result.npz"), "{e}");
}

/// With `objects`, every sample carries the layout's objects' recorded poses at its front
/// frame, in the task's order (the red block, the blue one, then the distractors), exactly;
/// without, none.
#[test]
fn samples_carry_the_task_objects_recorded_poses_when_asked() {
    let rec = recorded();
    let opts = SampleOptions {
        objects: true,
        ..options(TrackSource::None)
    };
    let samples = episode_samples(episode(), &opts).unwrap();
    assert!(!samples.is_empty());
    let mut moved = 0.0f64;
    for sample in &samples {
        let t = sample.origin.frame;
        let objects = &sample.observation.objects;
        let layout = rec.bodies[&rec.front_stamp(t)]
            .iter()
            .filter(|b| b.id >= OBJECT_BODY_BASE)
            .count();
        assert!(layout >= 3, "two blocks and a distractor or two");
        assert_eq!(objects.len(), layout);
        for (i, pose) in objects.iter().enumerate() {
            assert_eq!(
                *pose,
                rec.body_pose(t, OBJECT_BODY_BASE + i as u16),
                "frame {t}"
            );
        }
        let first = rec.body_pose(0, OBJECT_BODY_BASE);
        moved = moved.max((objects[0].translation.vector - first.translation.vector).norm());
    }
    // The red block is grasped within the episode: the poses are the frame's, not the first.
    assert!(moved > 1e-4, "the red block moved only {moved} m");
    let plain = episode_samples(episode(), &options(TrackSource::None)).unwrap();
    assert!(plain.iter().all(|s| s.observation.objects.is_empty()));
    // A replay gives a privileged policy the same poses.
    let source = geomvla_viewer::episode_source::EpisodeSource::open(episode()).unwrap();
    for sample in samples.iter().step_by(3) {
        let step = rec.front[sample.origin.frame];
        let objects = source.object_poses(step).unwrap();
        assert_eq!(objects, sample.observation.objects, "step {step}");
    }
}

/// The test episode's samples with patch labels over a `grid × grid` grid, without tracks.
fn labelled_samples(grid: usize) -> Vec<geomvla_model::train::Sample> {
    let opts = SampleOptions {
        patch_grid: Some(grid),
        ..options(TrackSource::None)
    };
    episode_samples(episode(), &opts).unwrap()
}

/// Patch labels count each cell of every view's body-id image (object pixels summed over the
/// cells equal those in the image), and the red block's recorded pose projects into a front
/// cell that the labels say shows it.
#[test]
fn patch_labels_count_the_body_id_images_and_find_the_block() {
    let grid = 8;
    let k = SEMANTIC_CLASSES;
    let samples = labelled_samples(grid);
    let rec = recorded();
    let red = OBJECT_BODY_BASE;
    for sample in [&samples[0], &samples[samples.len() / 2]] {
        let t = sample.origin.frame;
        let labels = sample.patch_labels.as_ref().unwrap();
        assert_eq!((labels.grid, labels.views.len()), (grid, 3));
        for (view, fractions) in sample.observation.views.iter().zip(&labels.views) {
            let f = fractions.as_ref().unwrap();
            assert_eq!(f.len(), grid * grid * k);
            let frame = &rec.steps[rec.front[t]]
                .frames
                .iter()
                .find(|f| f.frame.camera == view.name)
                .unwrap()
                .frame;
            let (w, h) = (frame.width as usize, frame.height as usize);
            assert_eq!((w % grid, h % grid), (0, 0), "cells of equal area");
            let area = (w / grid * h / grid) as f64;
            for (class, is) in [
                (
                    PatchClass::Object(0),
                    Box::new(|id: u16| id == red) as Box<dyn Fn(u16) -> bool>,
                ),
                (PatchClass::Table, Box::new(|id| id == TABLE_BODY_ID)),
                (PatchClass::Nothing, Box::new(|id| id == BODY_NONE)),
            ] {
                let pixels = frame.body_id.iter().filter(|&&id| is(id)).count() as f64;
                let counted: f64 = (0..grid * grid)
                    .map(|c| f[c * k + class.index()] as f64 * area)
                    .sum();
                assert!(
                    (counted - pixels).abs() < 1e-3 * pixels.max(1.0),
                    "{} frame {t} {class:?}: {counted} vs {pixels} pixels",
                    view.name
                );
            }
        }
        // The block's centre, where the recorded pose puts it, is in a front cell showing it.
        let front = &sample.observation.views[0];
        let centre = rec.body_pose(t, red) * Point3::origin();
        let [u, v, _] = project(front, &centre).unwrap();
        let (col, row) = (
            (u + 0.5) as usize * grid / front.width as usize,
            (v + 0.5) as usize * grid / front.height as usize,
        );
        let shown = labels.views[0].as_ref().unwrap()
            [(row * grid + col) * k + PatchClass::Object(0).index()];
        assert!(
            shown > 0.0,
            "frame {t}: cell ({row}, {col}) shows no red block"
        );
    }
    // Without a patch grid there are no labels.
    assert!(sim_samples().iter().all(|s| s.patch_labels.is_none()));
}

/// The geometry labels of the cells showing the red block point at where its recorded pose
/// projects and carry the heading of its x axis in the image, four-fold (both projected here
/// from points of the recorded pose).
#[test]
fn geometry_labels_point_at_the_block_and_carry_its_heading() {
    use geomvla_model::semantic::geometry::{GEOMETRY_FIELDS, MAX_OFFSET_CELLS};
    let grid = 8;
    let samples = labelled_samples(grid);
    let rec = recorded();
    let red = OBJECT_BODY_BASE;
    let mut checked = 0;
    for sample in [&samples[0], &samples[samples.len() / 2]] {
        let t = sample.origin.frame;
        let labels = sample.patch_labels.as_ref().unwrap();
        assert_eq!(labels.geometry.len(), 3);
        let pose = rec.body_pose(t, red);
        for (v, view) in sample.observation.views.iter().enumerate() {
            let classes = labels.views[v].as_ref().unwrap();
            let geometry = labels.geometry[v].as_ref().unwrap();
            let Some([u, w, _]) = project(view, &(pose * Point3::origin())) else {
                continue;
            };
            let [u1, w1, _] = project(view, &(pose * Point3::new(0.01, 0.0, 0.0))).unwrap();
            let phi = (w1 - w).atan2(u1 - u);
            let (cw, ch) = (
                view.width as f64 / grid as f64,
                view.height as f64 / grid as f64,
            );
            for cell in 0..grid * grid {
                let red_share = classes[cell * SEMANTIC_CLASSES + PatchClass::Object(0).index()];
                if red_share < 0.5 {
                    continue;
                }
                let g = &geometry[cell * GEOMETRY_FIELDS..(cell + 1) * GEOMETRY_FIELDS];
                assert!((g[5] - red_share).abs() < 1e-6, "offset weight {g:?}");
                let (row, col) = ((cell / grid) as f64, (cell % grid) as f64);
                // Pixel centres at integer coordinates: the cell's centre is half a pixel in.
                let ox = (u + 0.5) / cw - (col + 0.5);
                let oy = (w + 0.5) / ch - (row + 0.5);
                let clamp = |o: f64| o.clamp(-MAX_OFFSET_CELLS as f64, MAX_OFFSET_CELLS as f64);
                assert!(
                    (g[2] as f64 - clamp(ox)).abs() < 1e-4
                        && (g[3] as f64 - clamp(oy)).abs() < 1e-4,
                    "{} frame {t} cell {cell}: offset {g:?} vs ({ox}, {oy})",
                    view.name
                );
                assert!(g[4] > 0.0, "an upright block has a heading");
                assert!(
                    (g[0] as f64 - (4.0 * phi).cos()).abs() < 0.05
                        && (g[1] as f64 - (4.0 * phi).sin()).abs() < 0.05,
                    "{} frame {t}: heading {g:?} vs {phi} rad",
                    view.name
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 2, "only {checked} block cells checked");
}
