//! Peer check of `export lerobot` with the readers LeRobot uses (pyarrow, pandas, PyAV, numpy):
//! `tests/lerobot/peer_check.py` on a fresh export with depth and on an appended one.
//!
//! The Python comes from `GEOMVLA_PEER_PYTHON`, else the workspace's `.venv` (the README's
//! test command creates it from `tests/lerobot/requirements.txt`); without either the test
//! fails and says how to make one.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod lerobot_fixture;
mod record_fixture;

use std::path::{Path, PathBuf};
use std::process::Command;

use geomvla_recorder::lerobot::{EpisodeSelection, ExportOptions, export};
use lerobot_fixture::record_session;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("GEOMVLA_PEER_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = workspace().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "no Python for the LeRobot peer check: run `python3 -m venv .venv && \
         .venv/bin/pip install -r tests/lerobot/requirements.txt` in the workspace, or set \
         GEOMVLA_PEER_PYTHON"
    );
    venv
}

fn peer_check(dataset: &Path) -> String {
    let script = workspace().join("tests/lerobot/peer_check.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(dataset)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "peer check of {} failed:\n{stdout}\n{}",
        dataset.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn lerobot_readers_accept_fresh_and_appended_exports() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    record_session(&a, 2, 0.8);
    record_session(&b, 1, 0.5);
    let options = ExportOptions {
        episodes: EpisodeSelection::All,
        depth: true,
        ..ExportOptions::default()
    };
    let out = tmp.path().join("dataset");
    export(&[a], &out, &options, &mut |_| {}).unwrap();
    let fresh = peer_check(&out);
    assert!(fresh.contains("\"episodes\": 2"), "{fresh}");
    assert!(fresh.contains("observation.images.front_depth"), "{fresh}");

    let append = ExportOptions {
        append: true,
        ..options
    };
    export(&[b], &out, &append, &mut |_| {}).unwrap();
    let appended = peer_check(&out);
    assert!(appended.contains("\"episodes\": 3"), "{appended}");
}
