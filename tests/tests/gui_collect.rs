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

#[test]
fn collect_screen_before_a_session() {
    let mut h = harness(
        [1280.0, 800.0],
        CollectScreen::new(small_station()),
        |ui, s| s.ui(ui),
    );
    h.run_steps(3);
    h.snapshot_options("collect_screen", &snapshot_options());
}

#[test]
fn record_next_rerecord_stop_leaves_the_kept_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("session");
    let mut screen = CollectScreen::new(small_station());
    screen.station_path = write_small_station(dir.path()).display().to_string();
    screen.args.robot = RobotKind::Sim;
    screen.args.leader = LeaderKind::Scripted;
    screen.args.task = "stack_blocks".into();
    screen.args.episodes = 10;
    screen.args.out = session.clone();
    screen.args.countdown = Some(0.0);
    screen.args.reset_time = Some(0.3);
    screen.args.episode_time = 30.0;
    let mut h = harness([1280.0, 800.0], screen, |ui, s| s.ui(ui));
    h.step();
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
    // Q stops the session, the same key as in `geomvla record`.
    h.event(egui::Event::Text("Q".into()));
    step_until(&mut h, TIMEOUT, "the session to end", |s| !s.running());
    let s = h.state();
    assert!(s.error.is_none(), "{:?}", s.error);
    // The plots run on the session's clock (seconds from its first tick), not the epoch.
    let (first, last) = s.plot_span().unwrap();
    assert!(
        first >= 0.0 && last > first && last < 300.0,
        "{first} … {last} s"
    );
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
