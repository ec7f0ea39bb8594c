//! A healthy run says nothing that reads as an error: without `XDG_RUNTIME_DIR` (a headless
//! CI box, a container) the headless renderer's Mesa drivers printed
//! `error: XDG_RUNTIME_DIR is invalid or not set in the environment.` twice.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod cli;

#[test]
fn a_headless_snapshot_without_a_runtime_dir_prints_no_error_line() {
    let out = tempfile::tempdir().unwrap();
    let run = cli::geomvla()
        .env_remove("XDG_RUNTIME_DIR")
        .args(["snapshot", "--sim", "stack_blocks", "--out"])
        .arg(out.path().join("snap"))
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr),
    );
    assert!(run.status.success(), "{stderr}");
    assert!(out.path().join("snap/view_perspective.png").is_file());
    for line in stdout.lines().chain(stderr.lines()) {
        assert!(
            !line.trim_start().to_lowercase().starts_with("error"),
            "a healthy run printed `{line}`"
        );
    }
}
