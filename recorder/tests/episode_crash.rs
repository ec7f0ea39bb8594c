//! Episodes cut off by a crash: truncated files read up to their last complete chunk, and
//! `recover` writes a properly closed copy. Includes a real SIGKILL of a recording process.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod episode_fixture;

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use episode_fixture::*;
use geomvla_recorder::episode::{
    EpisodeReader, EpisodeStatus, EpisodeWriter, WriterOptions, recover, topics,
};

const W: u32 = 320;
const H: u32 = 240;

/// A finished two-second episode with small chunks (many cut points).
fn finished_episode(path: &Path) {
    let mut w = EpisodeWriter::create(
        path,
        meta(1, &CAMERAS[..1], W, H, false),
        &[],
        WriterOptions {
            queue_capacity: 1024,
            chunk_size: 256 << 10,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    for k in 0..100 {
        assert!(w.record_tick(tick(k)).unwrap());
        if k % 5 == 0 || k % 5 == 2 || k % 5 == 4 {
            let j = k / 5 * 3 + [0, 0, 1, 1, 2][k as usize % 5];
            assert!(
                w.record_frame(frame(CAMERAS[0], 0, j, W, H, false))
                    .unwrap()
            );
        }
    }
    w.finish(false, None).unwrap();
}

#[test]
fn truncated_episode_reads_to_last_chunk_and_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let full_path = dir.path().join("episode_000001.mcap");
    finished_episode(&full_path);
    let full = EpisodeReader::open(&full_path).unwrap();
    let all: Vec<_> = full.messages().map(Result::unwrap).collect();
    let bytes = std::fs::read(&full_path).unwrap();

    for fraction in [0.35, 0.6, 0.9, 0.999] {
        let cut = (bytes.len() as f64 * fraction) as usize;
        let cut_path = dir.path().join(format!("cut_{cut}.mcap"));
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let r = EpisodeReader::open(&cut_path).unwrap();
        assert!(!r.is_complete(), "cut at {cut}");
        assert!(r.valid_len() <= cut as u64);
        // The final `finished` record sits just before the summary: only the last cut keeps it.
        let status = if fraction < 0.95 {
            EpisodeStatus::Recording
        } else {
            EpisodeStatus::Finished
        };
        assert_eq!(r.meta().status, status, "cut at {cut}");
        let got: Vec<_> = r.messages().map(Result::unwrap).collect();
        // Only a cut inside the summary keeps every message.
        let lost_some = got.len() < all.len();
        assert!(
            !got.is_empty() && (lost_some || fraction > 0.95),
            "cut at {cut}: {}",
            got.len()
        );
        // What is readable is exactly a set of original messages (compare by content).
        for m in &got {
            assert!(
                all.iter().any(|a| a.log_time == m.log_time
                    && a.channel.topic == m.channel.topic
                    && a.data == m.data),
                "cut at {cut}: message on {} at {} not in the original",
                m.channel.topic,
                m.log_time
            );
        }

        let fixed = dir.path().join(format!("fixed_{cut}.mcap"));
        let report = recover(&cut_path, &fixed).unwrap();
        assert!(!report.source_complete);
        assert_eq!(report.messages, got.len() as u64);
        assert_eq!(report.lost_bytes, cut as u64 - r.valid_len());
        let f = EpisodeReader::open(&fixed).unwrap();
        assert!(f.is_complete());
        let repaired = if status == EpisodeStatus::Finished {
            EpisodeStatus::Finished
        } else {
            EpisodeStatus::Recovered
        };
        assert_eq!(f.meta().status, repaired);
        assert_eq!(f.meta().task, "transfer_cube");
        let again: Vec<_> = f.messages().map(Result::unwrap).collect();
        assert_eq!(again.len(), got.len());
        for (a, b) in again.iter().zip(&got) {
            assert_eq!(
                (a.log_time, &a.channel.topic, &a.data),
                (b.log_time, &b.channel.topic, &b.data)
            );
        }
        // The repaired file has a summary the mcap crate reads.
        let fb = std::fs::read(&fixed).unwrap();
        assert!(mcap::Summary::read(&fb).unwrap().is_some());
        // Steps still reconstruct from a repaired file.
        assert!(f.steps().map(Result::unwrap).count() > 0);
    }

    // Recovering a complete file copies everything and keeps it `finished`.
    let copy = dir.path().join("copy.mcap");
    let report = recover(&full_path, &copy).unwrap();
    assert!(report.source_complete);
    assert_eq!(report.messages, all.len() as u64);
    assert_eq!(
        EpisodeReader::open(&copy).unwrap().meta().status,
        EpisodeStatus::Finished
    );
}

/// Environment variable that turns [`sigkill_child_entry`] into the recording child.
const CHILD_ENV: &str = "GEOMVLA_EPISODE_SIGKILL_CHILD";

/// Harness entry of the child process of [`episode_survives_sigkill`], not a test of its own
/// (ignored; it refuses to run unless [`CHILD_ENV`] names the episode to record). Records
/// until killed: ticks at 50 Hz and frames at 30 Hz, stamped with a monotonic clock; every
/// tick stamp handed to the writer is appended to `<episode>.ticks` first-hand, so the parent
/// knows what was queued.
#[test]
#[ignore = "the child process of episode_survives_sigkill"]
fn sigkill_child_entry() {
    let path = std::env::var(CHILD_ENV)
        .unwrap_or_else(|_| panic!("the recording child of episode_survives_sigkill: run that"));
    let path = std::path::PathBuf::from(path);
    let mut log = std::fs::File::create(path.with_extension("ticks")).unwrap();
    let mut w = EpisodeWriter::create(
        &path,
        meta(2, &CAMERAS[..1], W, H, false),
        &[],
        WriterOptions {
            chunk_interval: Duration::from_millis(500),
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let start = Instant::now();
    let (mut k, mut j) = (0u64, 0u64);
    loop {
        let now = start.elapsed().as_nanos() as u64;
        if now >= k * TICK_NS {
            let stamp = T0 + now;
            if w.record_tick(tick_at(k, stamp)).unwrap() {
                writeln!(log, "{stamp}").unwrap();
            }
            k += 1;
        }
        if now >= j * FRAME_NS {
            w.record_frame(frame_at(CAMERAS[0], 0, j % 8, T0 + now, W, H, false))
                .unwrap();
            j += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn episode_survives_sigkill() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000002.mcap");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "sigkill_child_entry",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Let it record for about three seconds of ticks, then SIGKILL it (Child::kill on Unix).
    let ticks_path = path.with_extension("ticks");
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let n = std::fs::read_to_string(&ticks_path).map_or(0, |s| s.lines().count());
        if n >= 150 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "child recorded only {n} ticks in 30 s"
        );
        assert!(child.try_wait().unwrap().is_none(), "child exited early");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(!status.success());

    let logged: Vec<u64> = std::fs::read_to_string(&ticks_path)
        .unwrap()
        .lines()
        .filter_map(|l| l.parse().ok())
        .collect();
    let last_logged = *logged.last().unwrap();

    let r = EpisodeReader::open(&path).unwrap();
    assert!(
        !r.is_complete(),
        "a killed recorder cannot have written the footer"
    );
    let fixed = dir.path().join("recovered.mcap");
    recover(&path, &fixed).unwrap();
    let f = EpisodeReader::open(&fixed).unwrap();
    assert!(f.is_complete());
    let ticks: Vec<u64> = f
        .messages()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == topics::follower("left"))
        .map(|m| m.log_time)
        .collect();
    let last = *ticks.last().expect("ticks recovered");
    // No gaps: every queued tick up to the last recovered one is there.
    let expected: Vec<u64> = logged.iter().copied().filter(|&t| t <= last).collect();
    assert_eq!(ticks, expected);
    // At most about one second lost (chunks close every 0.5 s, plus the queue).
    let lost_s = (last_logged - last) as f64 / 1e9;
    assert!(lost_s <= 1.0, "lost {lost_s:.3} s of ticks");
    assert!(ticks.len() >= 100, "{} ticks recovered", ticks.len());
    // Frames are recovered too.
    assert!(f.channel(&topics::color(CAMERAS[0])).unwrap().message_count > 30);
    eprintln!(
        "SIGKILL: {} ticks queued, {} recovered, {lost_s:.3} s lost",
        logged.len(),
        ticks.len()
    );
}
