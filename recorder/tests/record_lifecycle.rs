//! The episode lifecycle driven by synthetic key presses through the real recorder:
//! record → next → re-record → stop leaves exactly the kept episodes and their index.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod record_fixture;

use crossbeam_channel::{Sender, unbounded};
use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::leader::keyboard::KeyboardSource;
use geomvla_recorder::episode::{EpisodeReader, Session};
use geomvla_recorder::lifecycle::{EventSource, LifecycleConfig, LifecycleEvent};
use geomvla_recorder::record::RecorderStatus;
use geomvla_recorder::sim::Task;
use record_fixture::*;

/// Presses keys on given control ticks (one poll per tick), through the keyboard key map.
struct ScheduledKeys {
    tick: u64,
    schedule: Vec<(u64, u8)>,
    keys: Sender<u8>,
    keyboard: KeyboardSource,
}

impl EventSource for ScheduledKeys {
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        for &(t, key) in &self.schedule {
            if t == self.tick {
                self.keys.send(key).unwrap();
            }
        }
        self.tick += 1;
        self.keyboard.poll_events()
    }
}

#[test]
fn record_next_rerecord_stop_produces_the_session() {
    let dir = tempfile::tempdir().unwrap();
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: 30 * S,
        reset_ns: S / 2,
        episodes: 10,
    };
    let (tx, rx) = unbounded();
    let keys = ScheduledKeys {
        tick: 0,
        // tick 20: next (keep episode 0); reset 25 ticks; episode 1 starts at tick 45;
        // tick 80: re-record (discard it, start again); tick 100: stop (keep).
        schedule: vec![(20, b'N'), (80, b'R'), (90, b'S'), (100, b'Q')],
        keys: tx,
        keyboard: KeyboardSource::from_keys(rx),
    };
    let (stx, srx) = unbounded();
    let recorder = scripted_recorder(
        small_station(),
        Task::TransferMarker,
        dir.path(),
        lifecycle,
        Pacing::Simulated,
    )
    .add_events(Box::new(keys))
    .with_status(stx);
    let report = recorder.run().unwrap();
    let status: Vec<_> = srx.try_iter().collect();
    let recorded: Vec<_> = status
        .iter()
        .filter_map(|s| match s {
            RecorderStatus::Recording { episode } => Some(*episode),
            _ => None,
        })
        .collect();
    assert_eq!(recorded, [0, 1, 1]);
    assert!(status.contains(&RecorderStatus::Discarded { episode: 1 }));

    let mut files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(
        files,
        ["episode_000000.mcap", "episode_000001.mcap", "index.jsonl"]
    );
    let session = Session::open(dir.path()).unwrap();
    let eps: Vec<_> = session.entries().iter().map(|e| e.episode).collect();
    assert_eq!(eps, [0, 1]);
    assert_eq!(report.episodes, session.entries());
    // Episode 0: ticks 0..20; the re-recorded episode 1: ticks 80..100, marked a success.
    let lens: Vec<_> = session
        .entries()
        .iter()
        .map(|e| {
            EpisodeReader::open(dir.path().join(&e.file))
                .unwrap()
                .steps()
                .count()
        })
        .collect();
    assert_eq!(lens, [20, 20]);
    assert!(session.entries()[1].success);
    assert!(
        !session.entries()[0].success,
        "transfer_marker is not done in 0.4 s"
    );
}
