//! The calibration overlay of a replayed frame: through the episode's own calibration the
//! cameras show the robot's outline and almost no depth marked off; with the front camera moved by
//! 2 cm its panel turns red where the rendering misses, and only its panel; a camera the
//! station lacks is an error naming it.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod fixture;

use fixture::*;
use geomvla_recorder::station::CameraMount;
use geomvla_viewer::calibration_overlay::CalibrationOverlay;
use geomvla_viewer::episode_source::EpisodeSource;
use nalgebra::{Translation3, Vector3};

/// Pixels of `overlay` that differ from `rgb` in the outline colours (robot, table) and
/// tinted red.
fn marks(rgb: &[u8], overlay: &[u8]) -> (usize, usize) {
    let (mut outline, mut red) = (0, 0);
    for (a, b) in rgb.chunks(3).zip(overlay.chunks(3)) {
        match b {
            [40, 255, 90] | [60, 140, 255] => outline += 1,
            _ if a != b => red += 1,
            _ => {}
        }
    }
    (outline, red)
}

#[test]
fn the_overlay_marks_a_moved_camera_only() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.4);
    let source = EpisodeSource::open(&episode).unwrap();
    let frame = source.frame(source.len() / 2, 64, 0).unwrap();
    let station = source.station().clone();
    let own = CalibrationOverlay::new(&station)
        .unwrap()
        .images(&frame)
        .unwrap();
    assert_eq!(own.len(), frame.cameras.len());
    for (cam, img) in frame.cameras.iter().zip(&own) {
        let (outline, red) = marks(&cam.rgb, img);
        assert!(outline > 0, "{}: no outline", cam.name);
        // The camera image may be up to a control period older than the frame's joints: a
        // moving arm's edge can be marked, a few pixels of the 160×120.
        assert!(
            red < 40,
            "{}: {red} pixels off through its own calibration",
            cam.name
        );
    }

    let front = station
        .cameras
        .iter()
        .position(|c| c.name == "front")
        .unwrap();
    let mut moved = station.clone();
    let CameraMount::Base(t) = moved.cameras[front].mount else {
        panic!("the front camera is static");
    };
    moved.cameras[front].mount =
        CameraMount::Base(Translation3::from(Vector3::new(0.02, 0.0, 0.02)) * t);
    let off = CalibrationOverlay::new(&moved)
        .unwrap()
        .images(&frame)
        .unwrap();
    for (c, (cam, img)) in frame.cameras.iter().zip(&off).enumerate() {
        let (_, red) = marks(&cam.rgb, img);
        if c == front {
            let share = red as f64 / (cam.rgb.len() / 3) as f64;
            assert!(share > 0.05, "front: only {red} pixels marked");
        } else {
            assert_eq!(img, &own[c], "{}: not moved, same overlay", cam.name);
        }
    }

    let mut renamed = station.clone();
    renamed.cameras[front].name = "cam_high".into();
    let e = CalibrationOverlay::new(&renamed)
        .unwrap()
        .images(&frame)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no camera `front`"), "{e}");
}
