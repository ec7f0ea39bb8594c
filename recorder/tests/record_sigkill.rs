//! A recording process killed with SIGKILL mid-episode leaves a file from which everything
//! but the last second is recovered. The test re-executes itself as the recorder.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod record_fixture;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use geomvla_recorder::clock::Pacing;
use geomvla_recorder::episode::{EpisodeReader, EpisodeStatus, recover};
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::sim::Task;
use record_fixture::*;

const CHILD_ENV: &str = "GEOMVLA_RECORD_SIGKILL_CHILD";

/// The child: records a real-time episode with simulated cameras until killed. Not a test
/// of its own (ignored; it refuses to run without [`CHILD_ENV`]): the parent runs it with
/// `--ignored --exact`.
#[test]
#[ignore = "the child process of sigkill_mid_episode_recovers_all_but_one_second"]
fn sigkill_record_child() {
    let out = std::env::var(CHILD_ENV).unwrap_or_else(|_| {
        panic!("the recording child of sigkill_mid_episode_recovers_all_but_one_second: run that")
    });
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: 120 * S,
        reset_ns: 0,
        episodes: 1,
    };
    // Ranking three objects keeps the expert busy for the whole run.
    let recorder = scripted_recorder(
        small_station(),
        Task::RankByColor,
        std::path::Path::new(&out),
        lifecycle,
        Pacing::RealTime,
    )
    .with_sim_cameras();
    recorder.run().unwrap();
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn sigkill_mid_episode_recovers_all_but_one_second() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "sigkill_record_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let file = dir.path().join("episode_000000.mcap");
    let t0 = Instant::now();
    while !file.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "child never started recording"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(3000));
    let killed_ns = unix_ns();
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let fixed = dir.path().join("fixed.mcap");
    let rep = recover(&file, &fixed).unwrap();
    assert!(!rep.source_complete);
    let r = EpisodeReader::open(&fixed).unwrap();
    assert_eq!(r.meta().status, EpisodeStatus::Recovered);
    let steps: Vec<_> = r.steps().map(Result::unwrap).collect();
    let last = steps.last().expect("no steps recovered").stamp_ns;
    let first = steps[0].stamp_ns;
    let lost_s = killed_ns.saturating_sub(last) as f64 / 1e9;
    assert!(lost_s <= 1.0, "lost the last {lost_s:.3} s");
    // What was recovered is continuous from the start (no gap over a few ticks).
    let worst_gap = steps
        .windows(2)
        .map(|w| w[1].stamp_ns - w[0].stamp_ns)
        .max()
        .unwrap();
    assert!(
        worst_gap < 500_000_000,
        "gap of {} ms in {:.2} s",
        worst_gap / 1_000_000,
        (last - first) as f64 / 1e9
    );
    assert!(
        r.channel("/front/color")
            .is_some_and(|c| c.message_count > 0)
    );
}
