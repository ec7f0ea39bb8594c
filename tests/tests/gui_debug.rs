//! The Debug screen on a seeded simulated demonstration: golden images of the screen and of
//! the 3D view, the timeline, and errors from a corrupt episode and a wrong-preset checkpoint
//! shown in the UI.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod gui_common;

use egui_kittest::kittest::Queryable;
use geomvla_app::frames::Loaders;
use geomvla_app::gui::debug::DebugScreen;
use geomvla_model::checkpoint;
use geomvla_model::config::GeomVlaConfig;
use geomvla_recorder::sim::Task;
use geomvla_viewer::render3d::egui_view::{draws, preview_draws, view3d};
use geomvla_viewer::render3d::fixture::synthetic_prediction;
use geomvla_viewer::render3d::renderer::POINT_BUDGET;
use geomvla_viewer::render3d::scene::{PointBatch, Vertex};
use geomvla_viewer::render3d::sim_frame::scripted_frame;
use geomvla_viewer::render3d::{Layers, OrbitCamera, Scene3d};
use gui_common::*;
use std::sync::Arc;
use std::time::Duration;

const MINUTE: Duration = Duration::from_secs(60);

fn screen(loaders: Loaders) -> DebugScreen {
    let mut s = DebugScreen::new(small_station(), loaders);
    s.timings_visible = false;
    s
}

#[test]
fn debug_screen_shows_a_simulated_demonstration() {
    let mut h = harness([1280.0, 800.0], screen(Loaders::default()), |ui, s| {
        s.ui(ui)
    });
    h.step();
    h.state_mut().sim_seed = 1;
    h.get_by_label("Run").click();
    step_until(&mut h, MINUTE, "the first frame", |s| {
        !s.busy() && s.frame().is_some()
    });
    let f = h.state().frame().unwrap();
    assert_eq!(f.frame, 0);
    assert_eq!(f.cameras.len(), 3);
    assert!(!f.cloud.is_empty() && !f.recorded_future[0].is_empty());
    assert!(h.state().error.is_none());
    h.snapshot_options("debug_screen", &snapshot_options());

    // Stepping the timeline moves to the next frame, half a control-second later.
    h.get_by_label("Step >").click();
    step_until(&mut h, MINUTE, "frame 1", |s| {
        !s.busy() && s.frame().is_some_and(|f| f.frame == 1)
    });
    assert!(h.state().frame().unwrap().time_s > 0.0);
    // Play runs through the frames (10 per second); pause stops there.
    h.get_by_label("Play").click();
    step_until(&mut h, MINUTE, "playback to reach frame 4", |s| {
        s.frame().is_some_and(|f| f.frame >= 4)
    });
    h.get_by_label("Pause").click();
    h.run_steps(2);
    step_until(&mut h, MINUTE, "the last frame job", |s| !s.busy());
    let paused_at = h.state().frame().unwrap().frame;
    h.run_steps(30);
    assert_eq!(h.state().frame().unwrap().frame, paused_at);
    // A layer toggle takes the cloud out of the view without touching the frame.
    h.get_by_label("point cloud").click();
    h.run_steps(2);
    assert!(!h.state().layers.cloud);
}

#[test]
fn view3d_draws_a_seeded_frame_with_prediction() {
    let station = small_station();
    let mut frame = scripted_frame(&station, Task::StackBlocks, 2, 60, 1).unwrap();
    frame.prediction = Some(synthetic_prediction(&frame, 16, 7));
    let scene = Arc::new(Scene3d::from_frame(&frame, &Layers::default()));
    let mut h = harness(
        [640.0, 480.0],
        OrbitCamera::station_default(),
        move |ui, cam| {
            egui::CentralPanel::default()
                .frame(egui::Frame::NONE)
                .show(ui, |ui| {
                    let size = ui.available_size();
                    view3d(ui, size, scene.clone(), 1, cam);
                });
        },
    );
    h.run_steps(2);
    h.snapshot_options("view3d", &snapshot_options());
    // Dragging orbits the camera; double-click resets it.
    let home = *h.state();
    h.drag_at(egui::pos2(320.0, 240.0));
    h.hover_at(egui::pos2(360.0, 250.0));
    h.drop_at(egui::pos2(360.0, 250.0));
    h.run_steps(2);
    assert_ne!(h.state().yaw, home.yaw);
}

/// The scene cache: frames with nothing changed blit the last image without drawing the
/// scene; a camera move draws it once more (after a preview over a big cloud), a new scene
/// version once more.
#[test]
fn view3d_draws_only_when_the_scene_or_the_camera_changes() {
    let station = small_station();
    let frame = scripted_frame(&station, Task::StackBlocks, 2, 60, 1).unwrap();
    let scene = Arc::new(Scene3d::from_frame(&frame, &Layers::default()));
    let points: usize = scene.points.iter().map(|b| b.points.len()).sum();
    let (mut h, rs) = harness_and_render_state(
        [320.0, 240.0],
        (OrbitCamera::station_default(), 1u64),
        move |ui, (cam, version)| {
            egui::CentralPanel::default()
                .frame(egui::Frame::NONE)
                .show(ui, |ui| {
                    let size = ui.available_size();
                    view3d(ui, size, scene.clone(), *version, cam);
                });
        },
    );
    let render = |h: &mut egui_kittest::Harness<'_, (OrbitCamera, u64)>, frames: usize| {
        for _ in 0..frames {
            h.step();
            h.render().unwrap();
        }
        draws(&rs)
    };
    let first = render(&mut h, 1);
    assert_eq!(first, 1);
    assert_eq!(render(&mut h, 5), first, "idle frames drew the scene again");
    h.state_mut().0.orbit(40.0, 0.0);
    let moved = render(&mut h, 3);
    // Over a cloud above the point budget the move draws a preview first (tested below).
    let previews = u64::from(points > POINT_BUDGET);
    assert_eq!(preview_draws(&rs), previews);
    assert_eq!(moved, first + 1 + previews, "a camera move draws once");
    h.state_mut().1 += 1;
    assert_eq!(
        render(&mut h, 3),
        moved + 1,
        "a new scene version draws once"
    );
}

/// The point budget: over a cloud larger than [`POINT_BUDGET`], a frame whose camera moved
/// draws a preview with fewer points, the next frame at rest draws every point, and that image
/// is exactly what a view opened at that camera shows.
#[test]
fn a_moving_camera_draws_a_preview_of_a_big_cloud_and_every_point_at_rest() {
    let station = small_station();
    let frame = scripted_frame(&station, Task::StackBlocks, 2, 60, 1).unwrap();
    let mut scene = Scene3d::from_frame(&frame, &Layers::default());
    // A 300 × 300 grid of points over the table (90 000, more than the budget).
    let grid: Vec<Vertex> = (0..300 * 300)
        .map(|i| Vertex {
            position: [
                0.1 + 0.5 * (i % 300) as f32 / 300.0,
                -0.25 + 0.5 * (i / 300) as f32 / 300.0,
                0.01,
            ],
            color: [255, (i % 256) as u8, 40, 255],
        })
        .collect();
    assert!(grid.len() > POINT_BUDGET);
    scene.points.push(PointBatch {
        size_px: 2.0,
        points: grid,
    });
    let scene = Arc::new(scene);
    let view = |camera: OrbitCamera| {
        let scene = scene.clone();
        harness_and_render_state([320.0, 240.0], camera, move |ui, cam| {
            egui::CentralPanel::default()
                .frame(egui::Frame::NONE)
                .show(ui, |ui| {
                    let size = ui.available_size();
                    view3d(ui, size, scene.clone(), 1, cam);
                });
        })
    };
    let (mut h, rs) = view(OrbitCamera::station_default());
    let frame = |h: &mut egui_kittest::Harness<'_, OrbitCamera>| {
        h.step();
        let image = h.render().unwrap();
        (draws(&rs), preview_draws(&rs), image)
    };
    assert_eq!(frame(&mut h).0, 1);
    h.state_mut().orbit(40.0, 0.0);
    let (d, p, moving) = frame(&mut h);
    assert_eq!((d, p), (2, 1), "a camera move draws the preview");
    let (d, p, rest) = frame(&mut h);
    assert_eq!((d, p), (3, 1), "the camera at rest draws every point");
    assert_eq!(frame(&mut h).0, 3, "and then nothing more");
    assert_ne!(moving, rest, "the preview leaves points out");
    let (mut fresh, _) = view(*h.state());
    fresh.step();
    assert_eq!(fresh.render().unwrap(), rest);
}

/// The Debug screen (1280×800, the app's loaders) with the checkpoint at `ckpt` loaded,
/// showing the first frame of a simulated demonstration with its prediction.
fn predicting_screen(ckpt: &std::path::Path) -> egui_kittest::Harness<'static, DebugScreen> {
    let loaders = geomvla_app::gui::loaders(
        &small_station(),
        geomvla_viewer::rerun_log::SinkSpec::Memory,
    );
    let mut h = harness([1280.0, 800.0], screen(loaders), |ui, s| s.ui(ui));
    h.step();
    h.state_mut().checkpoint_path = ckpt.display().to_string();
    h.get_by_label("Load checkpoint").click();
    h.step();
    h.get_by_label("Run").click();
    step_until(&mut h, MINUTE, "a predicted frame", |s| {
        !s.busy() && s.frame().is_some_and(|f| f.prediction.is_some())
    });
    h
}

/// One scripted stack_blocks episode of `seconds` (layout seed 2) on the small station,
/// recorded under `dir/session`: its path.
fn record_episode(dir: &std::path::Path, seconds: f64) -> std::path::PathBuf {
    let report = geomvla_app::commands::record::record(geomvla_app::recording::SessionOptions {
        seed: 2,
        station: Some(write_small_station(dir)),
        episode_time: seconds,
        fast: true,
        ..geomvla_app::recording::SessionOptions::scripted("stack_blocks", dir.join("session"))
    })
    .unwrap();
    dir.join("session").join(&report.episodes[0].file)
}

/// A Debug screen (1000×700, the app's loaders) opening a 0.4 s episode recorded under `dir`,
/// and a tiny checkpoint written to `dir/tiny` (its path) for the test to load.
fn opening_episode(
    dir: &std::path::Path,
) -> (
    egui_kittest::Harness<'static, DebugScreen>,
    std::path::PathBuf,
) {
    let episode = record_episode(dir, 0.4);
    let ckpt = dir.join("tiny");
    checkpoint::init_random("tiny", 0, &ckpt).unwrap();
    let mut h = harness([1000.0, 700.0], screen(app_loaders()), |ui, s| s.ui(ui));
    h.step();
    h.state_mut().episode_path = episode.display().to_string();
    h.get_by_label("Open episode").click();
    (h, ckpt)
}

/// The app's own loaders (the viewer's episode source and policy runner), Rerun in memory.
fn app_loaders() -> Loaders {
    geomvla_app::gui::loaders(
        &small_station(),
        geomvla_viewer::rerun_log::SinkSpec::Memory,
    )
}

#[test]
fn a_corrupt_episode_shows_an_error_not_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("episode_000000.mcap");
    std::fs::write(&bad, b"\x89MCAP0\r\nthis is not an episode").unwrap();
    let mut h = harness([1000.0, 700.0], screen(app_loaders()), |ui, s| s.ui(ui));
    h.step();
    h.state_mut().episode_path = bad.display().to_string();
    h.get_by_label("Open episode").click();
    step_until(&mut h, MINUTE, "the open to fail", |s| s.error.is_some());
    let e = h.state().error.clone().unwrap();
    assert!(e.contains("episode_000000.mcap"), "{e}");
    h.get_by_label_contains("Error: ");
    // The screen still works: a simulated run replaces the error.
    h.get_by_label("Run").click();
    step_until(&mut h, MINUTE, "a frame", |s| s.frame().is_some());
    assert!(h.state().error.is_none());
}

#[test]
fn a_checkpoint_of_the_wrong_preset_shows_an_error() {
    let dir = tempfile::tempdir().unwrap();
    checkpoint::init_random("tiny", 0, dir.path()).unwrap();
    // The tiny weights under a config.json that says `libero` (the configuration is
    // flattened into config.json beside `trained`).
    let mut cfg: serde_json::Value =
        serde_json::from_str(&GeomVlaConfig::preset("libero").unwrap().to_json()).unwrap();
    cfg["trained"] = false.into();
    std::fs::write(dir.path().join("config.json"), cfg.to_string()).unwrap();
    let mut h = harness([1000.0, 700.0], screen(app_loaders()), |ui, s| s.ui(ui));
    h.step();
    h.state_mut().checkpoint_path = dir.path().display().to_string();
    h.get_by_label("Load checkpoint").click();
    step_until(&mut h, MINUTE, "the load to fail", |s| s.error.is_some());
    let e = h.state().error.clone().unwrap();
    assert!(e.contains("libero"), "{e}");
    h.get_by_label_contains("Error: ");
}

#[test]
fn debug_screen_with_a_tiny_model() {
    let dir = tempfile::tempdir().unwrap();
    checkpoint::init_random("tiny", 3, dir.path()).unwrap();
    let mut h = predicting_screen(dir.path());
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    let p = h.state().frame().unwrap().prediction.clone().unwrap();
    assert!(!p.anchors.is_empty() && !p.actions[0].is_empty());
    // Each anchor with valid depth has its trajectory (anchor + H points), the others none.
    let horizon = GeomVlaConfig::preset("tiny").unwrap().trajectory.horizon;
    assert!(p.anchor_valid.iter().any(|v| *v));
    for (valid, t) in p.anchor_valid.iter().zip(&p.trajectories) {
        assert_eq!(t.len(), if *valid { horizon + 1 } else { 0 });
    }
    h.get_by_label_contains("untrained weights");
    // The checkpoint's temporary path differs run to run.
    let path_field = h.get_by_label("Checkpoint:").rect();
    h.mask(path_field);
    h.snapshot_options("debug_screen_tiny_model", &snapshot_options());
}

#[test]
fn a_recorded_episode_opens_with_its_prediction_error_and_goes_to_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let (mut h, ckpt) = opening_episode(dir.path());
    step_until(&mut h, MINUTE, "the episode's first frame", |s| {
        s.frame().is_some_and(|f| !f.cameras.is_empty())
    });
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    // The camera panels through the episode's calibration: it renders without an error.
    h.get_by_label("calibration overlay").click();
    h.run_steps(2);
    assert!(h.state().calibration_overlay, "{:?}", h.state().error);
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    h.state_mut().checkpoint_path = ckpt.display().to_string();
    h.get_by_label("Load checkpoint").click();
    step_until(&mut h, MINUTE, "the prediction", |s| {
        s.frame().is_some_and(|f| f.prediction.is_some())
    });
    let f = h.state().frame().unwrap();
    assert!(
        f.action_error.is_some(),
        "the prediction is compared with what the demonstrator did next"
    );
    h.get_by_label("Send to Rerun").click();
    h.step();
    let status = h.state().status().unwrap_or_default().to_string();
    assert!(status.contains("sent to Rerun (memory)"), "{status:?}");
}

#[test]
fn the_debug_screen_samples_more_seeds_and_asks_another_instruction() {
    let dir = tempfile::tempdir().unwrap();
    checkpoint::init_random("tiny", 3, dir.path()).unwrap();
    let mut h = predicting_screen(dir.path());
    assert!(h.state().frame().unwrap().alternatives.is_empty());
    // Four samples: the prediction and seeds 1, 2, 3 beside it, each chunk its own.
    h.state_mut().set_policy_samples(4);
    let other = "put the blue block on the red block";
    h.state_mut().other_instruction = other.to_string();
    h.get_by_label("Ask").click();
    step_until(
        &mut h,
        MINUTE,
        "four samples and another instruction",
        |s| !s.busy() && s.frame().is_some_and(|f| f.alternatives.len() == 4),
    );
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    let f = h.state().frame().unwrap().clone();
    let main = f.prediction.as_ref().unwrap();
    let seeds: Vec<u64> = f.alternatives.iter().map(|a| a.seed).collect();
    assert_eq!(seeds, [1, 2, 3, 0]);
    for a in &f.alternatives[..3] {
        assert_eq!(a.instruction, None);
        assert_ne!(a.prediction.actions, main.actions, "seed {}", a.seed);
    }
    // Another instruction, same seed: the language path moves the trajectories.
    let asked = &f.alternatives[3];
    assert_eq!(asked.instruction.as_deref(), Some(other));
    assert_ne!(asked.prediction.trajectories, main.trajectories);
    h.get_by_label_contains("4 samples: chunk ends spread");
    h.get_by_label_contains("put the blue block on the red block\u{201d}: trajectory ends move");
    // Clearing the instruction and going back to one sample drops the alternatives.
    h.state_mut().other_instruction.clear();
    h.get_by_label("Ask").click();
    h.state_mut().set_policy_samples(1);
    step_until(&mut h, MINUTE, "the prediction alone", |s| {
        !s.busy() && s.frame().is_some_and(|f| f.alternatives.is_empty())
    });
}

#[test]
fn a_second_checkpoint_predicts_beside_the_first_until_dropped() {
    let (first, second) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    checkpoint::init_random("tiny", 3, first.path()).unwrap();
    checkpoint::init_random("tiny", 4, second.path()).unwrap();
    let mut h = predicting_screen(first.path());
    let label = second.path().display().to_string();
    h.state_mut().second_checkpoint_path = label.clone();
    h.get_by_label("Load second checkpoint").click();
    step_until(&mut h, MINUTE, "the second checkpoint's prediction", |s| {
        !s.busy() && s.frame().is_some_and(|f| !f.alternatives.is_empty())
    });
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    let f = h.state().frame().unwrap().clone();
    let [a] = &f.alternatives[..] else {
        panic!("one alternative, got {}", f.alternatives.len());
    };
    assert_eq!(a.checkpoint.as_deref(), Some(label.as_str()));
    // The first checkpoint's prediction and its error stay the frame's own.
    let main = f.prediction.as_ref().unwrap();
    let own = geomvla_viewer::action_error::action_error(&main.actions, &f.recorded_future);
    assert!(own.is_some());
    assert_eq!(f.action_error, own);
    // Other weights, same frame and seed: another chunk and other trajectories.
    assert_ne!(a.prediction.actions, main.actions);
    assert_ne!(a.prediction.trajectories, main.trajectories);
    h.get_by_label_contains(&format!("second: {label}"));
    // It follows the timeline: the next frame has its prediction too.
    h.state_mut().seek(1);
    step_until(&mut h, MINUTE, "frame 1 with both predictions", |s| {
        !s.busy()
            && s.frame()
                .is_some_and(|f| f.frame == 1 && f.alternatives.len() == 1)
    });
    h.get_by_label("Drop second").click();
    step_until(&mut h, MINUTE, "the first checkpoint alone", |s| {
        !s.busy() && s.frame().is_some_and(|f| f.alternatives.is_empty())
    });
}

#[test]
fn a_sweep_plots_each_querys_action_error_and_a_click_jumps_there() {
    let dir = tempfile::tempdir().unwrap();
    let (mut h, ckpt) = opening_episode(dir.path());
    h.state_mut().checkpoint_path = ckpt.display().to_string();
    h.get_by_label("Load checkpoint").click();
    step_until(&mut h, MINUTE, "the first prediction", |s| {
        !s.busy() && s.frame().is_some_and(|f| f.prediction.is_some())
    });
    // The frame on screen is plotted already; the sweep adds every other frame it queried.
    assert_eq!(h.state().errors().len(), 1);
    h.get_by_label("Sweep action error").click();
    step_until(&mut h, MINUTE, "the sweep", |s| {
        !s.busy() && s.errors().len() > 1
    });
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    let errors = h.state().errors();
    let len = errors.len();
    // Every frame with a recorded future to compare with: all but the last.
    assert!(len >= 10, "{errors:?}");
    let frames: Vec<usize> = errors.iter().map(|(i, _)| *i).collect();
    assert_eq!(frames, (0..len).collect::<Vec<_>>());
    assert!(errors.iter().all(|(_, e)| e.is_finite() && *e > 0.0));
    // A click near the plot's right end jumps to a late frame.
    let rect = h.state().error_plot_rect.unwrap();
    let at = egui::pos2(rect.left() + 0.85 * rect.width(), rect.center().y);
    h.hover_at(at);
    h.step();
    h.drag_at(at);
    h.step();
    h.drop_at(at);
    step_until(&mut h, MINUTE, "the clicked frame", |s| {
        !s.busy() && s.frame().is_some_and(|f| f.frame as usize > len / 2)
    });
    // The temporary paths differ run to run.
    for field in ["Episode:", "Checkpoint:"] {
        let rect = h.get_by_label(field).rect();
        h.mask(rect);
    }
    h.snapshot_options("debug_screen_error_plot", &snapshot_options());
}

/// A file dropped on the window, as the windowing integration hands it over.
#[derive(Debug)]
struct Dropped(std::path::PathBuf);

impl egui::DroppedFile for Dropped {
    fn path(&self) -> &std::path::Path {
        &self.0
    }
    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}

fn drop_on(h: &mut egui_kittest::Harness<'_, DebugScreen>, path: &std::path::Path) {
    h.input_mut()
        .dropped_files
        .push(Arc::new(Dropped(path.to_path_buf())));
    h.step();
}

#[test]
fn dropped_episodes_and_checkpoints_open_and_are_offered_again_from_the_recent_list() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.2);
    let ckpt = dir.path().join("tiny");
    checkpoint::init_random("tiny", 0, &ckpt).unwrap();
    let recent_file = dir.path().join("config").join("recent.json");

    let mut s = screen(app_loaders());
    s.keep_recent(&recent_file);
    let mut h = harness([1000.0, 700.0], s, |ui, s| s.ui(ui));
    h.step();
    // Something else dropped: an error naming it, nothing opened.
    let notes = dir.path().join("notes.txt");
    std::fs::write(&notes, "hello").unwrap();
    drop_on(&mut h, &notes);
    let err = h.state().error.clone().unwrap_or_default();
    assert!(
        err.contains("notes.txt") && err.contains("not an episode"),
        "{err}"
    );
    drop_on(&mut h, &episode);
    drop_on(&mut h, &ckpt);
    step_until(
        &mut h,
        MINUTE,
        "the dropped episode with a prediction",
        |s| !s.busy() && s.frame().is_some_and(|f| f.prediction.is_some()),
    );
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    assert_eq!(h.state().recent.episodes, std::slice::from_ref(&episode));
    assert_eq!(h.state().recent.checkpoints, std::slice::from_ref(&ckpt));

    // A new window reads the list back and opens the episode from it.
    let mut s = screen(app_loaders());
    s.keep_recent(&recent_file);
    let mut h = harness([1000.0, 700.0], s, |ui, s| s.ui(ui));
    h.step();
    h.get_by_label("Recent episodes").click();
    h.run_steps(3);
    h.get_by_label(&episode.display().to_string()).click();
    step_until(&mut h, MINUTE, "the episode from the recent list", |s| {
        !s.busy() && s.frame().is_some_and(|f| !f.cameras.is_empty())
    });
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    assert_eq!(h.state().episode_path, episode.display().to_string());
}

#[test]
fn the_picker_opens_an_episode_from_a_folder_and_names_a_folder_that_is_not_there() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.2);
    let mut h = harness([1000.0, 700.0], screen(app_loaders()), |ui, s| s.ui(ui));
    // The picker starts in the folder typed in the field.
    h.state_mut().episode_path = dir.path().display().to_string();
    h.step();
    h.get_by_label("Browse episodes…").click();
    // A window's first frame only measures it.
    h.run_steps(4);
    // A folder that is not there: named in the picker, which stays where it was.
    let missing = dir.path().join("no such folder");
    h.get_by_label("Go to:").focus();
    h.get_by_label("Go to:")
        .type_text(&missing.display().to_string());
    h.get_by_label("Go").click();
    h.run_steps(2);
    let err = h.state_mut().picker_mut().unwrap().error.clone().unwrap();
    assert!(err.contains("no such folder"), "{err}");
    h.get_by_label_contains("no such folder: ");
    // Into the session folder, then the episode.
    h.get_by_label("session/").click();
    h.run_steps(2);
    let name = episode.file_name().unwrap().to_string_lossy().into_owned();
    h.get_by_label(&name).click();
    step_until(&mut h, MINUTE, "the picked episode", |s| {
        !s.busy() && s.frame().is_some_and(|f| !f.cameras.is_empty())
    });
    assert!(h.state_mut().picker_mut().is_none(), "the picker closes");
    assert_eq!(h.state().episode_path, episode.display().to_string());
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
}

#[test]
fn clicking_an_anchor_picks_its_trajectory_and_says_how_far_it_moves() {
    use geomvla_viewer::render3d::anchor_pick::anchor_at;
    let dir = tempfile::tempdir().unwrap();
    checkpoint::init_random("tiny", 3, dir.path()).unwrap();
    let mut h = predicting_screen(dir.path());
    let p = h.state().frame().unwrap().prediction.clone().unwrap();
    let rect = h.state().view_rect.unwrap();
    let camera = h.state().view_camera();
    let (w, hgt) = (rect.width().round() as u32, rect.height().round() as u32);
    // An anchor that is the one picked at its own pixel (not hidden by a nearer one).
    let (i, at) = (0..p.anchors.len())
        .find_map(|i| {
            let a = p.anchors[i];
            let s = camera.project(
                &nalgebra::Point3::new(a[0] as f64, a[1] as f64, a[2] as f64),
                w,
                hgt,
            )?;
            (anchor_at(&p, &camera, w, hgt, s, 8.0) == Some(i)
                && s[0] > 20.0
                && s[1] > 20.0
                && s[0] < w as f64 - 20.0
                && s[1] < hgt as f64 - 20.0)
                .then_some((i, rect.left_top() + egui::vec2(s[0] as f32, s[1] as f32)))
        })
        .unwrap();
    h.hover_at(at);
    h.step();
    h.drag_at(at);
    h.step();
    h.drop_at(at);
    h.run_steps(2);
    assert_eq!(h.state().picked_anchor, Some(i));
    let grid = (p.anchors.len() as f64).sqrt().round() as usize;
    h.get_by_label_contains(&format!(
        "anchor {i} (row {}, column {})",
        i / grid,
        i % grid
    ));
    h.get_by_label_contains("(picked; click elsewhere to drop)");
    // A click on an empty corner of the view drops it.
    let empty = rect.left_top() + egui::vec2(3.0, 3.0);
    h.hover_at(empty);
    h.step();
    h.drag_at(empty);
    h.step();
    h.drop_at(empty);
    h.run_steps(2);
    assert_eq!(h.state().picked_anchor, None);
}

#[test]
fn trajectories_are_picked_by_the_object_they_start_on() {
    use geomvla_viewer::anchor_bodies::anchors_by_body;
    use geomvla_viewer::render3d::anchor_pick::anchor_motion;
    let dir = tempfile::tempdir().unwrap();
    checkpoint::init_random("tiny", 3, dir.path()).unwrap();
    let mut h = predicting_screen(dir.path());
    let f = h.state().frame().unwrap().clone();
    let p = f.prediction.clone().unwrap();
    // The simulated cameras' body ids name what each anchor starts on: every group is a
    // body of the scene, no anchor is in two, and the table holds most of them.
    let groups = anchors_by_body(&f, &p);
    let mut all: Vec<usize> = groups.iter().flat_map(|g| g.anchors.clone()).collect();
    all.sort();
    all.dedup();
    assert_eq!(
        all.len(),
        groups.iter().map(|g| g.anchors.len()).sum::<usize>()
    );
    assert!(groups.iter().all(|g| {
        f.body_names
            .iter()
            .any(|(id, n)| *id == g.body && *n == g.name)
    }));
    let table = groups
        .iter()
        .find(|g| g.name == "table")
        .expect("anchors on the table");
    assert!(table.anchors.len() * 2 > p.anchors.len(), "{groups:?}");
    // Picking it in the side panel names its anchors and their motion, and draws them.
    let combo = || "Trajectories starting on:";
    h.get_by_role_and_label(egui::accesskit::Role::ComboBox, combo())
        .click();
    h.run_steps(2);
    h.get_by_label(&format!("table ({} anchors)", table.anchors.len()))
        .click();
    h.run_steps(2);
    assert_eq!(h.state().picked_body.as_deref(), Some("table"));
    let moves: Vec<f64> = table
        .anchors
        .iter()
        .map(|&i| anchor_motion(&p, i).unwrap().displacement_m * 1e3)
        .collect();
    let mean = moves.iter().sum::<f64>() / moves.len() as f64;
    h.get_by_label_contains(&format!(
        "table: {} anchors, moving {mean:.1} mm on average",
        table.anchors.len()
    ));
    // Back to none: the summary goes.
    h.get_by_role_and_label(egui::accesskit::Role::ComboBox, combo())
        .click();
    h.run_steps(2);
    h.get_by_label("none").click();
    h.run_steps(2);
    assert_eq!(h.state().picked_body, None);
    assert!(h.query_by_label_contains("anchors, moving").is_none());
}
