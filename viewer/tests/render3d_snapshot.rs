//! Headless snapshots: every view and camera panel is written as a PNG of the right size, the
//! same frame gives the same bytes, and the 3D views show the scene.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::render3d::renderer::BACKGROUND;
use geomvla_viewer::render3d::sim_frame::scripted_frame;
use geomvla_viewer::render3d::snapshot::SNAPSHOT_SIZE;
use geomvla_viewer::render3d::write_snapshots;

#[test]
fn write_snapshots_is_deterministic_and_complete() {
    let station = StationConfig::builtin_sim().unwrap();
    let frame = scripted_frame(&station, Task::PlaceBottles, 1, 25, 3).unwrap();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let files = write_snapshots(&frame, a.path()).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "view_perspective.png",
            "view_side.png",
            "view_top.png",
            "camera_front_color.png",
            "camera_front_depth.png",
            "camera_back_color.png",
            "camera_back_depth.png",
            "camera_wrist_color.png",
            "camera_wrist_depth.png",
        ]
    );
    write_snapshots(&frame, b.path()).unwrap();
    for (f, name) in files.iter().zip(&names) {
        let bytes = std::fs::read(f).unwrap();
        assert_eq!(bytes, std::fs::read(b.path().join(name)).unwrap(), "{name}");
        let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
        if name.starts_with("view_") {
            assert_eq!(img.dimensions(), SNAPSHOT_SIZE, "{name}");
            let drawn = img.pixels().filter(|p| p.0 != BACKGROUND).count();
            assert!(drawn > 20_000, "{name}: only {drawn} pixels drawn");
        } else {
            assert_eq!(img.dimensions(), (640, 480), "{name}");
        }
    }
    // A folder that cannot be created is an error naming it, not a panic.
    let blocker = a.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let e = write_snapshots(&frame, &blocker.join("out"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("file/out"), "{e}");
}
