//! The calibration check on a recorded simulated episode: the table and the follower rendered
//! at its recorded joints land on the measured depth (residual under 2 mm), and a camera whose
//! extrinsic is off by 1 cm and 1° shows it. Refinement brings a moved static camera back from a
//! task episode, and a moved wrist camera from the calibration sweep.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod record_fixture;

use geomvla_recorder::calibration::refine::refine_camera;
use geomvla_recorder::calibration::{CameraCheck, check_episode, recorded_frames};
use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::leader::SweepLeader;
use geomvla_recorder::episode::EpisodeReader;
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::{CameraMount, StationConfig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use record_fixture::*;

fn record_episode(dir: &std::path::Path) -> EpisodeReader {
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: 2 * S,
        reset_ns: 0,
        episodes: 1,
    };
    scripted_recorder(
        small_station(),
        Task::StackBlocks,
        dir,
        lifecycle,
        Pacing::Simulated,
    )
    .with_sim_cameras()
    .run()
    .unwrap();
    EpisodeReader::open(dir.join("episode_000000.mcap")).unwrap()
}

fn by_name<'a>(checks: &'a [CameraCheck], name: &str) -> &'a CameraCheck {
    checks.iter().find(|c| c.camera == name).unwrap()
}

/// 1 cm along the camera's (1, 1, 1) diagonal and 1° about a tilted axis, in its own frame.
fn nudge(t: &Isometry3<f64>) -> Isometry3<f64> {
    let off = Isometry3::from_parts(
        Translation3::new(0.00577, 0.00577, 0.00577),
        UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)),
            1f64.to_radians(),
        ),
    );
    t * off
}

#[test]
fn the_recorded_station_lands_on_its_depth_until_a_camera_moves() {
    let dir = tempfile::tempdir().unwrap();
    let reader = record_episode(dir.path());
    let station = reader.station().unwrap();
    let checks = check_episode(&reader, &station, 4).unwrap();
    for c in &checks {
        let (median, p90) = (c.median_mm().unwrap(), c.p90_mm().unwrap());
        eprintln!(
            "{}: {} frames, {} pixels, median {median:.2} mm, p90 {p90:.2} mm, {} occluded",
            c.camera,
            c.frames,
            c.residuals.abs_mm.len(),
            c.residuals.occluded
        );
        assert!(c.frames >= 10, "{c:?}");
        assert!(
            c.residuals.abs_mm.len() > 1000,
            "{}: the station in view",
            c.camera
        );
        assert!(
            median < 2.0 && p90 < 2.0,
            "{}: {median} / {p90} mm",
            c.camera
        );
    }
    // The front camera 1 cm and 1° off; the wrist camera's T_ee_cam likewise.
    let mut moved: StationConfig = station.clone();
    for cam in &mut moved.cameras {
        cam.mount = match cam.mount.clone() {
            CameraMount::Base(t) if cam.name == "front" => CameraMount::Base(nudge(&t)),
            CameraMount::Wrist { arm, t_ee_cam } => CameraMount::Wrist {
                arm,
                t_ee_cam: nudge(&t_ee_cam),
            },
            m => m,
        };
    }
    let off = check_episode(&reader, &moved, 4).unwrap();
    for name in ["front", "wrist"] {
        let (good, bad) = (by_name(&checks, name), by_name(&off, name));
        eprintln!(
            "{name} moved: median {:.1} mm, p90 {:.1} mm",
            bad.median_mm().unwrap(),
            bad.p90_mm().unwrap()
        );
        // Calibrated: p90 under 2 mm (0 here); moved: well past it.
        assert!(
            bad.p90_mm().unwrap() > 5.0 && good.p90_mm().unwrap() < 2.0,
            "{name}: p90 {:?} vs {:?}",
            bad.p90_mm(),
            good.p90_mm()
        );
    }
    // The back camera did not move: its residual is what it was.
    assert_eq!(by_name(&off, "back"), by_name(&checks, "back"));
}

/// Translation (mm) and rotation (degrees) between two poses.
fn gap(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1000.0,
        d.rotation.angle().to_degrees(),
    )
}

fn mount_pose(m: &CameraMount) -> Isometry3<f64> {
    match m {
        CameraMount::Base(t) => *t,
        CameraMount::Wrist { t_ee_cam, .. } => *t_ee_cam,
    }
}

#[test]
fn refinement_brings_a_moved_camera_back() {
    let dir = tempfile::tempdir().unwrap();
    let reader = record_episode(dir.path());
    let truth = reader.station().unwrap();
    let mut moved = truth.clone();
    for cam in &mut moved.cameras {
        let t = mount_pose(&cam.mount);
        cam.mount = match cam.mount.clone() {
            CameraMount::Base(_) => CameraMount::Base(nudge(&t)),
            CameraMount::Wrist { arm, .. } => CameraMount::Wrist {
                arm,
                t_ee_cam: nudge(&t),
            },
        };
    }
    let frames = recorded_frames(&reader, &moved, 2).unwrap();
    for (c, name, max_mm, max_deg) in [(0, "front", 2.0, 0.2), (2, "wrist", 3.0, 0.3)] {
        assert_eq!(moved.cameras[c].name, name);
        let t = std::time::Instant::now();
        let r = refine_camera(&moved, &frames, c, 1500).unwrap();
        let (mm, deg) = gap(&mount_pose(&truth.cameras[c].mount), &mount_pose(&r.mount));
        eprintln!(
            "{name}: {:.2} mm {:.3}° from the truth after {} evaluations ({:.1} s, converged {}), \
             p90 {:?} -> {:?} mm",
            mm,
            deg,
            r.evaluations,
            t.elapsed().as_secs_f64(),
            r.converged,
            r.before.quantile(0.9),
            r.after.quantile(0.9)
        );
        // Recovered, or it says which directions the frames leave open.
        assert!(
            (mm < max_mm && deg < max_deg) || r.weakest.is_some(),
            "{name}: {mm} mm, {deg}°"
        );
        eprintln!("{name}: weakest {:?}", r.weakest);
        if name == "front" {
            assert!(mm < max_mm && deg < max_deg && r.weakest.is_none());
            assert!(r.after.quantile(0.9).unwrap() < 2.0);
        }
    }
}

/// 5 cm along the camera's (1, 1, 1) diagonal and 5° about a tilted axis, in its own frame.
fn far(t: &Isometry3<f64>) -> Isometry3<f64> {
    let off = Isometry3::from_parts(
        Translation3::new(0.0289, 0.0289, 0.0289),
        UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(Vector3::new(1.0, -1.0, 0.5)),
            5f64.to_radians(),
        ),
    );
    t * off
}

/// From 5 cm and 5° off, refinement either finds the camera (residual back under 2 mm, within
/// 2 mm and 0.2° of the truth) or its residual says it did not.
#[test]
fn refinement_from_far_off_finds_the_camera_or_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let reader = record_episode(dir.path());
    let truth = reader.station().unwrap();
    let mut moved = truth.clone();
    let t = mount_pose(&moved.cameras[0].mount);
    moved.cameras[0].mount = CameraMount::Base(far(&t));
    let frames = recorded_frames(&reader, &moved, 2).unwrap();
    let r = refine_camera(&moved, &frames, 0, 1500).unwrap();
    let (mm, deg) = gap(&mount_pose(&truth.cameras[0].mount), &mount_pose(&r.mount));
    let p90 = r.after.quantile(0.9).unwrap();
    eprintln!(
        "front from 5 cm / 5°: {mm:.2} mm {deg:.3}° off after {} evaluations, p90 {:?} -> {p90} mm, converged {}",
        r.evaluations,
        r.before.quantile(0.9),
        r.converged
    );
    eprintln!("weakest {:?}", r.weakest);
    let found = mm < 2.0 && deg < 0.2;
    assert!(
        found || p90 >= 2.0 || r.weakest.is_some(),
        "a camera {mm} mm / {deg}° off was reported as found"
    );
}

/// The calibration sweep (`record --leader sweep`) shows the wrist camera the table from
/// enough sides that its `T_ee_cam`, 1 cm and 1° off, comes back within 3 mm and 0.3°, with
/// every direction pinned down. A task episode's first seconds do not (the test above). From
/// 5 cm and 5° off it finds the camera or says it did not.
#[test]
fn the_calibration_sweep_pins_the_wrist_camera_down() {
    let dir = tempfile::tempdir().unwrap();
    let station = small_station();
    let leader = SweepLeader::new(station.arms[0].gripper);
    let episode = record_one_episode(dir.path(), 120.0, leader);
    let reader = EpisodeReader::open(episode).unwrap();
    let truth = reader.station().unwrap();
    let wrist = truth
        .cameras
        .iter()
        .position(|c| c.name == "wrist")
        .unwrap();
    let mut moved = truth.clone();
    let t = mount_pose(&moved.cameras[wrist].mount);
    if let CameraMount::Wrist { t_ee_cam, .. } = &mut moved.cameras[wrist].mount {
        *t_ee_cam = nudge(&t);
    }
    let frames = recorded_frames(&reader, &moved, 12).unwrap();
    let n = frames.iter().filter(|f| f.camera == wrist).count();
    let start = std::time::Instant::now();
    let r = refine_camera(&moved, &frames, wrist, 3000).unwrap();
    let (mm, deg) = gap(
        &mount_pose(&truth.cameras[wrist].mount),
        &mount_pose(&r.mount),
    );
    eprintln!(
        "wrist on the sweep ({n} frames): {mm:.2} mm {deg:.3}° from the truth after {} \
         evaluations ({:.1} s, converged {}), p90 {:?} -> {:?} mm, weakest {:?}",
        r.evaluations,
        start.elapsed().as_secs_f64(),
        r.converged,
        r.before.quantile(0.9),
        r.after.quantile(0.9),
        r.weakest
    );
    assert!(mm < 3.0 && deg < 0.3, "{mm} mm, {deg}°");
    assert!(r.weakest.is_none(), "{:?}", r.weakest);
    assert!(r.after.quantile(0.9).unwrap() < 2.0);
    // From 5 cm and 5° off: found, or the residual or the weak direction says it was not.
    if let CameraMount::Wrist { t_ee_cam, .. } = &mut moved.cameras[wrist].mount {
        *t_ee_cam = far(&t);
    }
    let frames = recorded_frames(&reader, &moved, 12).unwrap();
    let r = refine_camera(&moved, &frames, wrist, 3000).unwrap();
    let (mm, deg) = gap(
        &mount_pose(&truth.cameras[wrist].mount),
        &mount_pose(&r.mount),
    );
    let p90 = r.after.quantile(0.9).unwrap();
    eprintln!(
        "wrist from 5 cm / 5° on the sweep: {mm:.2} mm {deg:.3}° after {} evaluations, p90 {:?} \
         -> {p90} mm, converged {}, weakest {:?}",
        r.evaluations,
        r.before.quantile(0.9),
        r.converged,
        r.weakest
    );
    assert!(
        (mm < 3.0 && deg < 0.3) || p90 >= 2.0 || r.weakest.is_some(),
        "a wrist camera {mm} mm / {deg}° off was reported as found"
    );
}
