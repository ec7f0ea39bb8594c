//! A simulated episode recorded through the real record path reads back exactly: every joint
//! state and action equal, depth and body ids exact, JPEG colour within tolerance.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod record_fixture;

use std::collections::HashMap;

use geomvla_recorder::clock::Pacing;
use geomvla_recorder::episode::{EpisodeReader, EpisodeStatus, Session};
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::sim::{Task, camera_due};
use record_fixture::*;

#[test]
fn recorded_sim_episode_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: S * 3 / 2,
        reset_ns: 0,
        episodes: 1,
    };
    let recorder = scripted_recorder(
        small_station(),
        Task::StackBlocks,
        dir.path(),
        lifecycle,
        Pacing::Simulated,
    )
    .with_sim_cameras();
    let (ttx, trx) = crossbeam_channel::unbounded();
    let (ftx, frx) = crossbeam_channel::unbounded();
    recorder.sink().tap(ttx, ftx);
    let report = recorder.run().unwrap();
    let ticks: Vec<_> = trx.try_iter().collect();
    let frames: Vec<_> = frx.try_iter().collect();

    // 1.5 s at 50 Hz; 30 fps × 3 cameras (t = 0, 1/30 s, … < 1.5 s: 45 frames each), nothing
    // dropped in lockstep.
    assert_eq!(ticks.len(), 75);
    let due = (1..=75).filter(|&s| camera_due(s, 50.0, 30.0)).count();
    assert_eq!(due, 45);
    assert_eq!(frames.len(), due * 3);
    assert_eq!(report.control.dropped_ticks, 0);
    assert!(
        report
            .cameras
            .iter()
            .all(|c| c.dropped == 0 && c.error.is_none())
    );
    assert_eq!(report.episodes.len(), 1);
    let entry = &report.episodes[0];
    assert_eq!(entry.file, "episode_000000.mcap");
    assert!(entry.health.healthy, "{:?}", entry.health);
    assert_eq!(
        Session::open(dir.path()).unwrap().entries(),
        &report.episodes[..]
    );

    let reader = EpisodeReader::open(dir.path().join(&entry.file)).unwrap();
    assert!(reader.is_complete());
    assert_eq!(reader.meta().status, EpisodeStatus::Finished);
    assert_eq!(reader.meta().instruction, Task::StackBlocks.instruction());
    // The station config and both arms' URDFs travel with the episode.
    let names: Vec<&str> = reader
        .attachments()
        .iter()
        .map(|a| a.name.as_str())
        .collect();
    assert_eq!(names, ["station.toml", "vx300s.urdf", "wx250s.urdf"]);
    assert!(
        String::from_utf8_lossy(&reader.attachments()[1].data).contains("<robot name=\"vx300s\">")
    );
    let steps: Vec<_> = reader.steps().map(Result::unwrap).collect();
    assert_eq!(steps.len(), ticks.len());
    for (s, t) in steps.iter().zip(&ticks) {
        assert_eq!(s.stamp_ns, t.stamp_ns);
        let (a, b) = (&s.arms[0], &t.arms[0]);
        assert_eq!(a.follower, b.follower);
        assert_eq!(a.leader, b.leader);
        assert_eq!(a.action, b.action);
        // Poses travel as f64 translation + quaternion.
        let (pa, pb) = (a.ee_pose.unwrap(), b.ee_pose.unwrap());
        assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-12);
    }
    // Every recorded frame is exactly some step's frame (depth, body ids) up to JPEG (colour).
    let sent: HashMap<_, _> = frames
        .iter()
        .map(|f| ((f.camera.clone(), f.stamp_ns), f))
        .collect();
    let mut seen = std::collections::HashSet::new();
    for s in &steps {
        for d in &s.frames {
            let f = &d.frame;
            let key = (f.camera.clone(), f.stamp_ns);
            let orig = sent.get(&key).expect("a frame that was not recorded");
            if !seen.insert(key) {
                continue;
            }
            assert_eq!(f.depth_mm, orig.depth_mm);
            assert_eq!(f.body_id, orig.body_id);
            let err: u64 = f
                .color
                .iter()
                .zip(&orig.color)
                .map(|(a, b)| (*a as i32 - *b as i32).unsigned_abs() as u64)
                .sum();
            let mean = err as f64 / f.color.len() as f64;
            assert!(mean < 3.0, "{}: mean JPEG error {mean}", f.camera);
        }
    }
    assert_eq!(seen.len(), frames.len());
}
