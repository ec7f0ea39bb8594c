//! The preview before a session (what the GUI's Collect screen shows before recording): the
//! station runs in real time and streams through the live tap — ticks and every camera —
//! while nothing is recorded and no directory is made; the session's options then begin
//! recording on the same devices, and a preview ended without them leaves nothing behind.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod record_fixture;

use std::collections::BTreeSet;
use std::path::Path;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Sender, unbounded};
use geomvla_recorder::clock::Pacing;
use geomvla_recorder::episode::{EpisodeReader, LiveFeed, live_tap};
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::record::{RecordError, RecordOptions, SessionReport};
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use record_fixture::*;

fn lifecycle() -> LifecycleConfig {
    LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: S / 2,
        reset_ns: 0,
        episodes: 1,
    }
}

/// Reads the feed until `ticks` ticks and a frame of every one of `cameras` came.
fn watch(live: &LiveFeed, ticks: usize, cameras: usize) -> (Vec<u64>, BTreeSet<String>) {
    let (mut stamps, mut seen) = (Vec::new(), BTreeSet::new());
    let deadline = Instant::now() + Duration::from_secs(60);
    while stamps.len() < ticks || seen.len() < cameras {
        assert!(
            Instant::now() < deadline,
            "{} ticks, cameras {seen:?}",
            stamps.len()
        );
        stamps.extend(live.ticks.try_iter().map(|t| t.stamp_ns));
        seen.extend(live.frames.try_iter().map(|f| f.camera));
        std::thread::sleep(Duration::from_millis(5));
    }
    (stamps, seen)
}

/// A previewing scripted stack_blocks recorder on `station` (options into `out`), running on
/// its own thread: the sender that begins it, its live feed and the run.
fn preview(
    station: StationConfig,
    out: &Path,
) -> (
    Sender<RecordOptions>,
    LiveFeed,
    JoinHandle<Result<SessionReport, RecordError>>,
) {
    let (begin, begin_rx) = unbounded();
    let recorder = scripted_recorder(
        station,
        Task::StackBlocks,
        out,
        lifecycle(),
        Pacing::RealTime,
    )
    .with_sim_cameras()
    .with_preview(begin_rx);
    let (tap, live) = live_tap(512, 8);
    recorder.sink().set_live_tap(tap);
    (begin, live, std::thread::spawn(move || recorder.run()))
}

#[test]
fn a_preview_streams_without_recording_then_begins_the_session() {
    let dir = tempfile::tempdir().unwrap();
    let station = small_station();
    let cameras = station.cameras.len();
    let previewed = dir.path().join("preview-options");
    let (begin, live, run) = preview(station, &previewed);

    let (before, seen) = watch(&live, 10, cameras);
    assert_eq!(seen.len(), cameras, "{seen:?}");
    assert!(before.windows(2).all(|w| w[1] > w[0]));
    assert!(!previewed.exists(), "the preview made its directory");

    // The session's own options: another directory and instruction.
    let out = dir.path().join("session");
    let mut options = record_options(Task::StackBlocks, &out, lifecycle(), Pacing::RealTime);
    options.instruction = "put the red block on the blue one".into();
    begin.send(options).unwrap();
    let report = run.join().unwrap().unwrap();
    assert_eq!(report.dir, out);
    assert_eq!(report.episodes.len(), 1);
    // The report is the session's: its 0.5 s episode, not the preview's ticks before it.
    assert!(report.control.ticks <= 30, "{} ticks", report.control.ticks);
    assert!(!previewed.exists());
    let episode = EpisodeReader::open(out.join(&report.episodes[0].file)).unwrap();
    assert!(episode.is_complete());
    assert_eq!(
        episode.meta().instruction,
        "put the red block on the blue one"
    );
    // The live tap kept streaming through the recording, after the preview's ticks.
    let after: Vec<u64> = live.ticks.try_iter().map(|t| t.stamp_ns).collect();
    assert!(after.len() >= 10, "{} ticks while recording", after.len());
    assert!(after[0] > *before.last().unwrap());
}

#[test]
fn a_preview_ended_without_a_session_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("session");
    let (begin, live, run) = preview(small_station(), &out);
    watch(&live, 5, 1);
    drop(begin);
    let report = run.join().unwrap().unwrap();
    assert!(report.episodes.is_empty());
    assert!(!out.exists(), "{} was made", out.display());
    assert_eq!(
        report.control.ticks, 0,
        "a preview's ticks are no session's"
    );
}

#[test]
fn a_preview_needs_real_time() {
    let dir = tempfile::tempdir().unwrap();
    let (_begin, begin_rx) = unbounded();
    let recorder = scripted_recorder(
        small_station(),
        Task::StackBlocks,
        dir.path(),
        lifecycle(),
        Pacing::Simulated,
    )
    .with_preview(begin_rx);
    match recorder.run() {
        Err(RecordError::Setup(why)) => assert!(why.contains("real time"), "{why}"),
        other => panic!("{:?}", other.map(|r| r.dir)),
    }
}
