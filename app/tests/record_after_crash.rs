//! A session directory holding an episode file that a crash cut off before it was indexed:
//! `geomvla inspect DIR` lists it with the command that repairs it, and `geomvla record` into
//! the directory says so, never overwrites it and numbers new episodes after it.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod cli;

use cli::{first_episode, geomvla, record};

#[test]
fn a_crashed_episode_is_listed_kept_and_numbered_after() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("session");
    let episode0 = first_episode(&out);
    // A crash mid-episode 1: its file holds the first part of a recording, the index nothing.
    let crashed = episode0[..episode0.len() / 2].to_vec();
    std::fs::write(out.join("episode_000001.mcap"), &crashed).unwrap();

    let inspect = geomvla().arg("inspect").arg(&out).output().unwrap();
    let text = String::from_utf8_lossy(&inspect.stdout);
    assert!(
        inspect.status.success(),
        "{}",
        String::from_utf8_lossy(&inspect.stderr)
    );
    let line = text
        .lines()
        .find(|l| l.starts_with("episode_000001.mcap"))
        .unwrap_or_else(|| panic!("inspect does not list the crashed episode:\n{text}"));
    assert!(
        line.contains("NOT IN THE INDEX") && line.contains("--recover"),
        "{line}"
    );
    assert!(
        !text
            .lines()
            .any(|l| l.starts_with("episode_000000.mcap") && l.contains("NOT IN")),
        "{text}"
    );

    let next = record(&out, 1, 5, None);
    let stderr = String::from_utf8_lossy(&next.stderr);
    assert!(next.status.success(), "{stderr}");
    assert!(
        stderr.contains("index does not know") && stderr.contains("episode_000001.mcap"),
        "record did not say so at start: {stderr}"
    );
    assert_eq!(
        std::fs::read(out.join("episode_000001.mcap")).unwrap(),
        crashed
    );
    assert_eq!(
        std::fs::read(out.join("episode_000000.mcap")).unwrap(),
        episode0
    );
    let index = std::fs::read_to_string(out.join("index.jsonl")).unwrap();
    let files: Vec<String> = index
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["file"].to_string())
        .collect();
    assert_eq!(
        files,
        ["\"episode_000000.mcap\"", "\"episode_000002.mcap\""],
        "{index}"
    );
}
