//! The Collect screen drives the recorder's own lifecycle on the simulated station: clicking
//! record → next → re-record and pressing Q (stop, as in `geomvla record`) leaves exactly the
//! kept episodes in the session directory. Plus a golden of the screen before a session, and
//! the Debug screen attached to a running session.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod gui_common;

use egui_kittest::kittest::Queryable;
use geomvla_app::frames::Loaders;
use geomvla_app::gui::Gui;
use geomvla_app::gui::collect::CollectScreen;
use geomvla_app::recording::{LeaderKind, RobotKind};
use geomvla_recorder::episode::EpisodeReader;
use geomvla_recorder::lifecycle::LifecycleEvent;
use gui_common::*;
use std::time::Duration;

const TIMEOUT: Duration = Duration::from_secs(90);

/// Before a session the station previews: the camera panels fill, the follower is posed
/// from the simulated station's joint states (its start pose, not the all-zero one), the 3D
/// view holds the scene's cloud and the plots run on the preview's clock, while nothing is
/// recorded and no session directory is made.
#[test]
fn collect_screen_before_a_session() {
    // A fixed relative path: it is shown in the golden.
    let out = std::path::PathBuf::from("collect-preview-never-created");
    assert!(!out.exists());
    let mut screen = CollectScreen::new(small_station());
    screen.args.out = out.clone();
    let mut h = harness([1280.0, 800.0], screen, |ui, s| s.ui(ui));
    step_until(&mut h, TIMEOUT, "the preview's cameras and ticks", |s| {
        s.camera_names().len() == 3 && s.plot_span().is_some_and(|(a, b)| b > a + 0.2)
    });
    let s = h.state();
    assert!(s.previewing() && !s.running());
    assert!(s.error.is_none(), "{:?}", s.error);
    let station: Vec<String> = small_station()
        .cameras
        .into_iter()
        .map(|c| c.name)
        .collect();
    assert_eq!(s.camera_names(), station);
    assert!(s.cloud_points() > 1000, "{} points", s.cloud_points());
    assert_eq!(s.plot_time_label(), "time since the preview started (s)");
    let (first, last) = s.plot_span().unwrap();
    assert!(first >= 0.0 && last < 60.0, "{first} … {last} s");
    let start = geomvla_recorder::sim::SimWorld::new(small_station(), Vec::new()).arms[0].position;
    let posed = s.arms()[0].joints;
    assert!(
        posed.iter().zip(&start).all(|(a, b)| (a - b).abs() < 1e-3),
        "{posed:?} against the start pose {start:?}"
    );
    assert!(posed.iter().take(6).any(|q| q.abs() > 0.1), "{posed:?}");
    assert!(!out.exists(), "the preview made {}", out.display());
    // The plots' axes move with the clock: they are masked; everything else is the golden.
    h.run_steps(2);
    let rects = h.state().plot_rects().to_vec();
    let mut image = h.render().unwrap();
    let scale = image.width() as f32 / 1280.0;
    for r in rects {
        let r = r.expand(2.0);
        for y in (r.top() * scale) as u32..((r.bottom() * scale) as u32).min(image.height()) {
            for x in (r.left() * scale) as u32..((r.right() * scale) as u32).min(image.width()) {
                image.put_pixel(x, y, image::Rgba([255, 0, 255, 255]));
            }
        }
    }
    egui_kittest::image_snapshot_options(&image, "collect_screen", &snapshot_options());
}

/// A station file picked with the picker replaces the built-in station: the preview restarts
/// with it (its 160×120 cameras instead of 640×480), and the session folder is picked the
/// same way.
#[test]
fn a_picked_station_file_restarts_the_preview_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let station = write_small_station(dir.path());
    std::fs::create_dir(dir.path().join("sessions")).unwrap();
    let mut h = harness(
        [1280.0, 800.0],
        CollectScreen::new(small_station()),
        |ui, s| s.ui(ui),
    );
    let width = |s: &CollectScreen| s.cameras().first().map(|c| c.intrinsics.width);
    step_until(&mut h, TIMEOUT, "the built-in station's cameras", |s| {
        width(s) == Some(640)
    });
    h.get_by_label("Browse stations…").click();
    // A window's first frame only measures it.
    h.run_steps(4);
    h.get_by_label("Go to:").focus();
    h.get_by_label("Go to:")
        .type_text(&dir.path().display().to_string());
    h.get_by_label("Go").click();
    h.run_steps(2);
    h.get_by_label("station.toml").click();
    step_until(&mut h, TIMEOUT, "the picked station's cameras", |s| {
        width(s) == Some(160)
    });
    let s = h.state();
    assert_eq!(s.station_path, station.display().to_string());
    assert!(s.previewing() && s.error.is_none(), "{:?}", s.error);
    // The session folder: a folder picked as it is.
    h.get_by_label("Browse folders…").click();
    h.run_steps(4);
    h.get_by_label("Go to:").focus();
    h.get_by_label("Go to:")
        .type_text(&dir.path().join("sessions").display().to_string());
    h.get_by_label("Go").click();
    h.run_steps(2);
    h.get_by_label("Choose this folder").click();
    h.run_steps(2);
    assert_eq!(h.state().args.out, dir.path().join("sessions"));
}

#[test]
fn record_next_rerecord_stop_leaves_the_kept_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("session");
    let mut screen = CollectScreen::new(small_station());
    screen.station_path = write_small_station(dir.path()).display().to_string();
    screen.args.robot = RobotKind::Sim;
    screen.args.leader = LeaderKind::Scripted;
    // The preview first runs another task: "Start session" restarts it with the session's.
    screen.args.task = "transfer_marker".into();
    screen.args.episodes = 10;
    screen.args.out = session.clone();
    screen.args.countdown = Some(0.0);
    screen.args.reset_time = Some(0.3);
    screen.args.episode_time = 30.0;
    let mut h = harness([1280.0, 800.0], screen, |ui, s| s.ui(ui));
    step_until(&mut h, TIMEOUT, "the preview", |s| s.previewing());
    h.state_mut().args.task = "stack_blocks".into();
    h.get_by_label("Start session").click();
    step_until(&mut h, TIMEOUT, "episode 0", |s| {
        s.log.iter().any(|l| l == "recording episode 0")
    });
    std::thread::sleep(Duration::from_millis(400));
    h.get_by_label("Next (N)").click();
    step_until(
        &mut h,
        TIMEOUT,
        "episode 0 saved, episode 1 recording",
        |s| s.episodes.len() == 1 && s.log.iter().any(|l| l == "recording episode 1"),
    );
    std::thread::sleep(Duration::from_millis(400));
    h.get_by_label("Re-record (R)").click();
    step_until(
        &mut h,
        TIMEOUT,
        "episode 1 discarded and recorded again",
        |s| {
            let recs = s.log.iter().filter(|l| *l == "recording episode 1").count();
            s.log.iter().any(|l| l == "discarded episode 1") && recs == 2
        },
    );
    std::thread::sleep(Duration::from_millis(400));
    h.step();
    // The plots run on the episode's clock (seconds from its start), not the epoch.
    let s = h.state();
    assert_eq!(s.plot_time_label(), "time since episode 1 started (s)");
    let (first, last) = s.plot_span().unwrap();
    assert!(
        first >= 0.0 && last > first && last < 300.0,
        "{first} … {last} s"
    );
    // Q stops the session, the same key as in `geomvla record`.
    h.event(egui::Event::Text("Q".into()));
    step_until(&mut h, TIMEOUT, "the session to end", |s| !s.running());
    let s = h.state();
    assert!(s.error.is_none(), "{:?}", s.error);
    assert_eq!(
        s.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(),
        [0, 1],
        "{:?}",
        s.log
    );
    let mut files: Vec<String> = std::fs::read_dir(&session)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(
        files,
        ["episode_000000.mcap", "episode_000001.mcap", "index.jsonl"]
    );
    let index = std::fs::read_to_string(session.join("index.jsonl")).unwrap();
    assert_eq!(index.lines().count(), 2, "{index}");
    for f in &files[..2] {
        let r = EpisodeReader::open(session.join(f)).unwrap();
        assert!(r.is_complete(), "{f}");
        assert_eq!(r.meta().task, "stack_blocks");
        // The scene is the session's task's, not the first preview's.
        let frame = geomvla_viewer::episode_source::EpisodeSource::open(session.join(f))
            .unwrap()
            .frame(0, 8, 1)
            .unwrap();
        assert!(
            frame.body_names.iter().any(|(_, n)| n == "red block"),
            "{:?}",
            frame.body_names
        );
    }
    // The screen lists both episodes with their health.
    let rows = h.query_all_by_label("ok").count() + h.query_all_by_label("UNHEALTHY").count();
    assert_eq!(rows, 2);
}

#[test]
fn the_debug_screen_attaches_to_a_running_session() {
    let dir = tempfile::tempdir().unwrap();
    let mut gui = Gui::new(small_station(), Loaders::default());
    gui.debug.timings_visible = false;
    let c = &mut gui.collect;
    c.station_path = write_small_station(dir.path()).display().to_string();
    c.args.out = dir.path().join("session");
    c.args.countdown = Some(0.0);
    c.args.episodes = 3;
    let mut h = harness([1280.0, 800.0], gui, |ui, g| g.ui(ui));
    h.step();
    h.get_by_label("Start session").click();
    step_until(&mut h, TIMEOUT, "episode 0", |g| {
        g.collect.log.iter().any(|l| l == "recording episode 0")
    });
    h.get_by_label("Debug").click();
    h.step();
    h.get_by_label("Attach to the Collect session").click();
    step_until(&mut h, TIMEOUT, "a live frame with cameras", |g| {
        g.debug
            .frame()
            .is_some_and(|f| f.cameras.len() == 3 && !f.cloud.is_empty())
    });
    let f = h.state().debug.frame().unwrap();
    assert_eq!(f.arms.len(), 1);
    // The simulated bodies are named, for picking trajectories by object.
    assert!(
        f.body_names.iter().any(|(_, n)| n == "red block"),
        "{:?}",
        f.body_names
    );
    // The wrist camera rides on the tool: its pose follows the posed end effector.
    let wrist = f.cameras.iter().find(|c| c.name == "wrist").unwrap();
    let gap = (wrist.t_world_cam.translation.vector - f.arms[0].ee_pose.translation.vector).norm();
    assert!(gap < 0.2, "wrist camera {gap} m from the tool");
    h.state().collect.send(LifecycleEvent::Stop);
    step_until(&mut h, TIMEOUT, "the session to end", |g| {
        !g.collect.running()
    });
    assert!(
        h.state().collect.error.is_none(),
        "{:?}",
        h.state().collect.error
    );
}
