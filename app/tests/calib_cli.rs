//! `geomvla calib check` / `calib refine` as a user runs them: a recorded simulated episode
//! checks out at 0 mm against its own calibration, a station file with the front camera moved
//! by about a centimetre shows that camera's residual, the others' unchanged, and refining
//! from that file writes a station whose front camera is back where it was; `--rerun` streams
//! every checked frame's overlay and residual.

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

fn check(episode: &std::path::Path, station: Option<&std::path::Path>, extra: &[&str]) -> String {
    let mut cmd = cli::geomvla();
    cmd.args(["calib", "check"]).arg(episode).args(extra);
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
    let rrd = dir.path().join("calib.rrd");
    let save = format!("save={}", rrd.display());
    let own = check(&episode, None, &["--rerun", &save]);
    for cam in ["front", "back", "wrist"] {
        assert_eq!(row(&own, cam), (0.0, 0.0), "{own}");
    }
    // Rerun got one overlay image and one 0 mm median per checked frame of each camera.
    let file = std::io::BufReader::new(std::fs::File::open(&rrd).unwrap());
    let mut rows: std::collections::BTreeMap<String, usize> = Default::default();
    for msg in rerun::external::re_log_encoding::DecoderApp::decode_eager(file).unwrap() {
        if let rerun::log::LogMsg::ArrowMsg(store, arrow) = msg.unwrap()
            && store.is_recording()
        {
            let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).unwrap();
            let entity = chunk.entity_path().to_string();
            *rows
                .entry(entity.trim_start_matches('/').to_string())
                .or_default() += chunk.num_rows();
        }
    }
    for cam in ["front", "back", "wrist"] {
        let frames: usize = own
            .lines()
            .find(|l| l.split_whitespace().next() == Some(cam))
            .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
            .unwrap();
        assert!(frames > 0, "{own}");
        for entity in [
            format!("calibration/{cam}/overlay"),
            format!("calibration/{cam}/depth_residual_mm"),
        ] {
            assert_eq!(rows.get(&entity), Some(&frames), "{entity} in {rows:?}");
        }
    }
    let eye = "eye = [0.95, 0.0, 0.62]";
    assert!(geomvla_assets::ALOHA2_SIM_STATION.contains(eye));
    let moved = geomvla_assets::ALOHA2_SIM_STATION.replacen(eye, "eye = [0.956, 0.006, 0.626]", 1);
    let station = dir.path().join("moved.toml");
    std::fs::write(&station, moved).unwrap();
    let off = check(&episode, Some(&station), &[]);
    let (median, p90) = row(&off, "front");
    assert!(median >= 2.0 && p90 >= 5.0, "{off}");
    assert_eq!(row(&off, "back"), (0.0, 0.0), "{off}");

    let refined = dir.path().join("refined.toml");
    let run = cli::geomvla()
        .args(["calib", "refine"])
        .arg(&episode)
        .arg("--station")
        .arg(&station)
        .args(["--camera", "front", "--frame-stride", "40", "--out"])
        .arg(&refined)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        said.contains("front: moved") && said.contains("wrote"),
        "{said}"
    );
    let truth = geomvla_recorder::station::StationConfig::builtin_sim().unwrap();
    let text = std::fs::read_to_string(&refined).unwrap();
    let back = geomvla_recorder::station::StationConfig::from_toml_str(&text, "refined.toml", None)
        .unwrap();
    let pose = |s: &geomvla_recorder::station::StationConfig| match s.cameras[0].mount {
        geomvla_recorder::station::CameraMount::Base(t) => t,
        _ => unreachable!("the front camera is static"),
    };
    let d = pose(&truth).inverse() * pose(&back);
    let (mm, deg) = (
        d.translation.vector.norm() * 1000.0,
        d.rotation.angle().to_degrees(),
    );
    assert!(
        mm < 2.0 && deg < 0.2,
        "{mm} mm {deg}° from the truth\n{said}"
    );
    let again = check(&episode, Some(&refined), &[]);
    assert!(row(&again, "front").1 < 2.0, "{again}");
}
