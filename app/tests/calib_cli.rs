//! `geomvla calib check` as a user runs it: a recorded simulated episode checks out at 0 mm
//! against its own calibration, and a station file with the front camera moved by about a
//! centimetre shows that camera's residual, the others' unchanged.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod cli;

/// `(median, p90)` of `camera`'s row in the check's table.
fn row(out: &str, camera: &str) -> (f64, f64) {
    let line = out
        .lines()
        .find(|l| l.split_whitespace().next() == Some(camera))
        .unwrap_or_else(|| panic!("no row for {camera} in\n{out}"));
    let f: Vec<&str> = line.split_whitespace().collect();
    (f[3].parse().unwrap(), f[4].parse().unwrap())
}

fn check(episode: &std::path::Path, station: Option<&std::path::Path>) -> String {
    let mut cmd = cli::geomvla();
    cmd.args(["calib", "check"]).arg(episode);
    if let Some(s) = station {
        cmd.arg("--station").arg(s);
    }
    let out = cmd.args(["--frame-stride", "10"]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn a_moved_front_camera_shows_in_its_residual() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("session");
    cli::first_episode(&session);
    let episode = session.join("episode_000000.mcap");
    let own = check(&episode, None);
    for cam in ["front", "back", "wrist"] {
        assert_eq!(row(&own, cam), (0.0, 0.0), "{own}");
    }
    let eye = "eye = [0.95, 0.0, 0.62]";
    assert!(geomvla_assets::ALOHA2_SIM_STATION.contains(eye));
    let moved = geomvla_assets::ALOHA2_SIM_STATION.replacen(eye, "eye = [0.956, 0.006, 0.626]", 1);
    let station = dir.path().join("moved.toml");
    std::fs::write(&station, moved).unwrap();
    let off = check(&episode, Some(&station));
    let (median, p90) = row(&off, "front");
    assert!(median >= 2.0 && p90 >= 5.0, "{off}");
    assert_eq!(row(&off, "back"), (0.0, 0.0), "{off}");
}
