//! Shared setup of the training tests: a short scripted stack_blocks episode recorded on the
//! small-camera simulated station.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use geomvla_recorder::clock::Pacing;
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::sim::Task;

#[path = "../../../recorder/tests/record_fixture/mod.rs"]
mod record_fixture;

/// Records `seconds` of the scripted stack_blocks expert into `dir`; returns the episode file.
pub fn record_small_episode(dir: &Path, seconds: u64) -> PathBuf {
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: seconds * record_fixture::S,
        reset_ns: 0,
        episodes: 1,
    };
    let report = record_fixture::scripted_recorder(
        record_fixture::small_station(),
        Task::StackBlocks,
        dir,
        lifecycle,
        Pacing::Simulated,
    )
    .with_sim_cameras()
    .run()
    .unwrap();
    dir.join(&report.episodes[0].file)
}
