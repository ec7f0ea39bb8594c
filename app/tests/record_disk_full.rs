//! A disk that fills mid-episode, made with a file-size limit (`RLIMIT_FSIZE`) on a real
//! `geomvla record` process: the episode ends at once with an error naming its file, the
//! file reads up to its last closed chunk, the index records the failure, and the episode
//! recorded before it, with its index line, stays byte-identical.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod cli;

use cli::{first_episode, record};
use geomvla_recorder::episode::EpisodeReader;

#[test]
fn a_full_disk_ends_the_episode_with_an_error_and_keeps_what_came_before() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("session");
    let episode0 = first_episode(&out);
    let index0 = std::fs::read_to_string(out.join("index.jsonl")).unwrap();
    let full_steps = EpisodeReader::open(out.join("episode_000000.mcap"))
        .unwrap()
        .steps()
        .count();

    // Files may grow to 4 MB: the next episode's file fills after a chunk or two.
    let limit = 4 << 20;
    assert!(
        episode0.len() as u64 > 2 * limit,
        "the test needs longer episodes"
    );
    let full = record(&out, 1, 1, Some(limit));
    let stderr = String::from_utf8_lossy(&full.stderr);
    assert!(
        !full.status.success(),
        "a full disk went unnoticed: {stderr}"
    );
    let file = "episode_000001.mcap";
    assert!(
        stderr.contains(&format!("EPISODE 1 FAILED ({file})")) && stderr.contains("File too large"),
        "the operator is not told which episode failed and why: {stderr}"
    );

    // What came before is untouched.
    assert_eq!(
        std::fs::read(out.join("episode_000000.mcap")).unwrap(),
        episode0
    );
    let index = std::fs::read_to_string(out.join("index.jsonl")).unwrap();
    assert!(index.starts_with(&index0), "{index}");
    let lines: Vec<serde_json::Value> = index
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{index}");
    assert!(lines[0].get("error").is_none());
    assert_eq!(lines[1]["file"], file);
    assert_eq!(lines[1]["success"], false);
    let error = lines[1]["error"].as_str().unwrap_or_default();
    assert!(
        error.contains(file) && error.contains("File too large"),
        "{error}"
    );

    // The cut file reads up to its last closed chunk: some of the episode, not all of it.
    let path = out.join(file);
    assert!(std::fs::metadata(&path).unwrap().len() <= limit);
    let reader = EpisodeReader::open(&path).unwrap();
    let steps = reader.steps().filter(|s| s.is_ok()).count();
    assert!(
        steps > 0 && steps < full_steps,
        "{steps} of {full_steps} steps"
    );
}
