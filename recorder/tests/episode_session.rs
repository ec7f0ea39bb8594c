//! Session directories: episode numbering, the index round trip, discarding, and the 90 %
//! health flag.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod episode_fixture;

use std::collections::BTreeMap;

use episode_fixture::*;
use geomvla_recorder::episode::{EpisodeWriter, Health, IndexEntry, Session, WriterOptions};

/// Records `ticks` ticks at `hz` into episode `n` of `session`, adds it to the index.
fn record(session: &mut Session, n: u32, hz: f64, ticks: u64) -> IndexEntry {
    let path = session.episode_path(n);
    let mut w = EpisodeWriter::create(
        &path,
        meta(n, &[], 0, 0, false),
        &[],
        WriterOptions {
            queue_capacity: 1024,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let period = (1e9 / hz) as u64;
    for k in 0..ticks {
        assert!(w.record_tick(tick_at(k, T0 + k * period)).unwrap());
    }
    let summary = w.finish(n.is_multiple_of(2), None).unwrap();
    let entry = IndexEntry::from_summary(&summary);
    session.add(entry.clone()).unwrap();
    entry
}

#[test]
fn health_flag_is_ninety_percent_of_target() {
    let stamps =
        |hz: f64, n: u64| -> Vec<u64> { (0..n).map(|k| (k as f64 * 1e9 / hz) as u64).collect() };
    let cams = |fps: f64| BTreeMap::from([("cam_high".to_string(), stamps(fps, 31))]);
    let ok = Health::from_stamps(&stamps(45.5, 51), 50.0, &cams(30.0), 30.0, 0);
    assert!(ok.healthy, "{ok:?}");
    assert!((ok.control_hz - 45.5).abs() < 1e-3);
    let slow = Health::from_stamps(&stamps(44.5, 51), 50.0, &cams(30.0), 30.0, 0);
    assert!(!slow.healthy, "{slow:?}");
    let slow_camera = Health::from_stamps(&stamps(50.0, 51), 50.0, &cams(26.9), 30.0, 0);
    assert!(!slow_camera.healthy, "{slow_camera:?}");
    let fine_camera = Health::from_stamps(&stamps(50.0, 51), 50.0, &cams(27.1), 30.0, 3);
    assert!(fine_camera.healthy);
    assert_eq!(fine_camera.dropped_frames, 3);
    // Jitter: one interval of 30 ms in a 20 ms loop.
    let mut jittery = stamps(50.0, 10);
    for s in &mut jittery[5..] {
        *s += 10_000_000;
    }
    let h = Health::from_stamps(&jittery, 50.0, &BTreeMap::new(), 30.0, 0);
    assert!(
        (h.worst_jitter_ms - 10.0).abs() < 1e-6,
        "{}",
        h.worst_jitter_ms
    );
}

/// A camera that dies after one second of a ten-second episode reads as 2.9 fps with a 9 s
/// gap, not as the 30 fps of its own first second; one that freezes for half a second keeps
/// a healthy mean rate but its gap flags the episode.
#[test]
fn health_sees_a_camera_that_stops_or_freezes() {
    let stamps = |hz: f64, from_s: f64, to_s: f64| -> Vec<u64> {
        let n = ((to_s - from_s) * hz).round() as u64;
        (0..=n)
            .map(|k| ((from_s + k as f64 / hz) * 1e9) as u64)
            .collect()
    };
    let ticks = stamps(50.0, 0.0, 10.0);
    let died = BTreeMap::from([("cam_high".to_string(), stamps(30.0, 0.0, 1.0))]);
    let h = Health::from_stamps(&ticks, 50.0, &died, 30.0, 0);
    assert!(!h.healthy, "{h:?}");
    assert!((h.camera_fps["cam_high"] - 3.0).abs() < 0.01, "{h:?}");
    assert!(
        (h.camera_longest_gap_ms["cam_high"] - 9000.0).abs() < 1.0,
        "{h:?}"
    );
    assert!((h.control_longest_gap_ms - 20.0).abs() < 1e-3, "{h:?}");

    let mut frozen = stamps(30.0, 0.0, 4.0);
    frozen.extend(stamps(30.0, 4.5, 10.0));
    let cams = BTreeMap::from([("cam_high".to_string(), frozen)]);
    let h = Health::from_stamps(&ticks, 50.0, &cams, 30.0, 0);
    assert!(h.camera_fps["cam_high"] >= 27.0, "{h:?}");
    assert!(
        (h.camera_longest_gap_ms["cam_high"] - 500.0).abs() < 1.0,
        "{h:?}"
    );
    assert!(!h.healthy, "a half-second freeze went unflagged: {h:?}");

    // The same streams without the freeze are healthy.
    let cams = BTreeMap::from([("cam_high".to_string(), stamps(30.0, 0.0, 10.0))]);
    assert!(Health::from_stamps(&ticks, 50.0, &cams, 30.0, 0).healthy);
}

#[test]
fn session_index_round_trip_numbering_and_discard() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("sessions/2026-12-13");
    let mut s = Session::create(&root).unwrap();
    assert_eq!(s.next_episode().unwrap(), 0);
    let e0 = record(&mut s, 0, 50.0, 60);
    assert_eq!(s.next_episode().unwrap(), 1);
    let e1 = record(&mut s, 1, 40.0, 60);
    let e2 = record(&mut s, 2, 47.0, 60);
    assert!(e0.health.healthy && !e1.health.healthy && e2.health.healthy);
    assert_eq!(e0.file, "episode_000000.mcap");
    assert!((e0.duration_s - 59.0 * 0.02).abs() < 1e-9);
    assert!(e0.success && !e1.success);
    assert_eq!(e0.task, "transfer_cube");

    let reopened = Session::open(&root).unwrap();
    assert_eq!(reopened.entries(), &[e0.clone(), e1.clone(), e2.clone()]);
    assert_eq!(reopened.next_episode().unwrap(), 3);

    // Discard the unhealthy one and re-record it under the same number.
    s.discard(1).unwrap();
    assert!(!s.episode_path(1).exists());
    let reopened = Session::open(&root).unwrap();
    assert_eq!(reopened.entries(), &[e0.clone(), e2.clone()]);
    let e1b = record(&mut s, 1, 50.0, 60);
    assert!(e1b.health.healthy);
    let reopened = Session::open(&root).unwrap();
    assert_eq!(reopened.entries(), &[e0, e2, e1b]);
    // An episode file on disk without an index entry still counts for numbering.
    std::fs::write(root.join(Session::file_name(9)), b"").unwrap();
    assert_eq!(reopened.next_episode().unwrap(), 10);
}

#[test]
fn bad_index_line_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("index.jsonl"),
        "\n{\"episode\": \"zero\"}\n",
    )
    .unwrap();
    let err = Session::open(dir.path()).err().unwrap().to_string();
    assert!(err.contains("index.jsonl:2"), "{err}");
}
