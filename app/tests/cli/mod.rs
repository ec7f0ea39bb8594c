//! Shared by the CLI tests: the real `geomvla` binary, run as a user would.

#![allow(dead_code)]

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output};

/// The `geomvla` binary of this build.
pub fn geomvla() -> Command {
    Command::new(env!("CARGO_BIN_EXE_geomvla"))
}

/// `geomvla record` of `episodes` scripted stack_blocks episodes into `out`, at most
/// `file_limit` bytes per file when given.
pub fn record(out: &Path, episodes: usize, seed: u64, file_limit: Option<u64>) -> Output {
    let mut cmd = geomvla();
    cmd.args(["record", "--robot", "sim", "--leader", "scripted"])
        .args(["--task", "stack_blocks", "--fast"])
        .args([
            "--episodes",
            &episodes.to_string(),
            "--seed",
            &seed.to_string(),
        ])
        .arg("--out")
        .arg(out);
    if let Some(limit) = file_limit {
        // SAFETY: between fork and exec the closure only calls the async-signal-safe
        // `setrlimit` and `signal`.
        unsafe {
            cmd.pre_exec(move || {
                let l = libc::rlimit {
                    rlim_cur: limit,
                    rlim_max: limit,
                };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &l) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // A write past the limit then fails with EFBIG instead of killing the process.
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                Ok(())
            });
        }
    }
    cmd.output().expect("geomvla runs")
}

/// Records one scripted episode (layout seed 0) into a new session `out` and returns the
/// bytes of its file, `episode_000000.mcap`.
pub fn first_episode(out: &Path) -> Vec<u8> {
    let first = record(out, 1, 0, None);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    std::fs::read(out.join("episode_000000.mcap")).expect("the first episode's file")
}
