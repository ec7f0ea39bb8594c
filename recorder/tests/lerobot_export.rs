//! `export lerobot` on recorded sim sessions: every frame's state and action equal the
//! episode's at that time, videos decode (openh264) close to the source JPEGs with exact
//! presentation times and a key frame per episode, depth round-trips exactly, `--append`
//! extends a dataset without touching its files, and bad input leaves nothing behind.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod lerobot_fixture;
mod record_fixture;

use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use geomvla_recorder::episode::{EpisodeReader, Session};
use geomvla_recorder::lerobot::layout::{data_file, video_file};
use geomvla_recorder::lerobot::source::grid_offset_ns;
use geomvla_recorder::lerobot::tables::{read_table, row_groups};
use geomvla_recorder::lerobot::{EpisodeSelection, ExportError, ExportOptions, export};
use lerobot_fixture::*;
use serde_json::Value;

/// The PSNR floor of a decoded video frame against its decoded source JPEG (160×120 sim
/// cameras at QP 24 measured 35.6–43 dB).
const PSNR_FLOOR_DB: f64 = 34.0;

fn all_episodes() -> ExportOptions {
    ExportOptions {
        episodes: EpisodeSelection::All,
        ..ExportOptions::default()
    }
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn column_i64(b: &RecordBatch, name: &str) -> Vec<i64> {
    let c = b.column_by_name(name).unwrap();
    c.as_primitive::<Int64Type>().values().to_vec()
}

fn column_vectors(b: &RecordBatch, name: &str) -> Vec<Vec<f32>> {
    let c = b.column_by_name(name).unwrap().as_fixed_size_list();
    (0..c.len())
        .map(|i| c.value(i).as_primitive::<Float32Type>().values().to_vec())
        .collect()
}

/// Hidden build or replaced directories beside `out`.
fn leftovers(out: &Path) -> Vec<PathBuf> {
    let parent = out.parent().unwrap();
    std::fs::read_dir(parent)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .collect()
}

#[test]
fn export_round_trips_state_action_video_and_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("session");
    record_session(&session, 2, 1.0);
    let out = tmp.path().join("dataset");
    let options = ExportOptions {
        depth: true,
        ..all_episodes()
    };
    let mut calls = 0;
    let report = export(std::slice::from_ref(&session), &out, &options, &mut |_| {
        calls += 1
    })
    .unwrap();
    assert_eq!(calls, 2);
    assert_eq!(report.total_episodes, 2);
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));

    let info = json(&out.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["fps"], 30);
    assert_eq!(info["total_episodes"], 2);
    assert_eq!(info["splits"]["train"], "0:2");
    let names = info["features"]["observation.state"]["names"]
        .as_array()
        .unwrap();
    assert_eq!(names.len(), 7);
    assert_eq!(names[0], "right_waist");
    assert_eq!(names[6], "right_gripper");
    let depth_feature = &info["features"]["observation.images.front_depth"];
    assert_eq!(depth_feature["info"]["is_depth_map"], true);
    assert_eq!(depth_feature["shape"], serde_json::json!([120, 160, 1]));

    let batches = read_table(&out.join(data_file(0))).unwrap();
    let table = arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap();
    let rows_per_episode = row_groups(&out.join(data_file(0))).unwrap();
    assert_eq!(rows_per_episode.len(), 2, "one row group per episode");
    let data: Vec<RecordBatch> = rows_per_episode
        .iter()
        .scan(0, |at, &n| {
            let b = table.slice(*at, n as usize);
            *at += n as usize;
            Some(b)
        })
        .collect();
    let episodes = read_table(&out.join("meta/episodes/chunk-000/file-000.parquet")).unwrap();
    let ep = &episodes[0];
    let entries = Session::open(&session).unwrap().entries().to_vec();
    let mut global = 0i64;
    let mut video_frame = 0usize;
    let cameras = ["front", "back", "wrist"];
    let tracks: Vec<Mp4Track> = cameras
        .iter()
        .map(|c| read_mp4(&out.join(video_file(&format!("observation.images.{c}"), 0))))
        .collect();
    let decoded: Vec<_> = tracks.iter().map(decode_track).collect();
    for (e, (entry, batch)) in entries.iter().zip(&data).enumerate() {
        let reader = EpisodeReader::open(session.join(&entry.file)).unwrap();
        let steps: Vec<_> = reader.steps().map(Result::unwrap).collect();
        let t0 = steps[0].stamp_ns;
        let n = batch.num_rows();
        assert_eq!(column_i64(ep, "length")[e], n as i64);
        assert_eq!(column_i64(ep, "dataset_from_index")[e], global);
        assert_eq!(column_i64(batch, "episode_index"), vec![e as i64; n]);
        assert_eq!(
            column_i64(batch, "index"),
            (global..global + n as i64).collect::<Vec<_>>()
        );
        // The grid covers the episode: its last point is within one frame of the last tick.
        let last_tick = steps.last().unwrap().stamp_ns;
        let last_grid = t0 + grid_offset_ns(n as u64 - 1, 30);
        assert!(last_grid <= last_tick && last_tick - last_grid < 1_000_000_000 / 30);

        let state = column_vectors(batch, "observation.state");
        let action = column_vectors(batch, "action");
        for (i, (s, a)) in state.iter().zip(&action).enumerate() {
            let t = t0 + grid_offset_ns(i as u64, 30);
            let step = steps.iter().rev().find(|st| st.stamp_ns <= t).unwrap();
            let want_s: Vec<f32> = step.arms[0].follower.position.map(|v| v as f32).to_vec();
            let want_a: Vec<f32> = step.arms[0].action.unwrap().map(|v| v as f32).to_vec();
            assert_eq!(s, &want_s, "episode {e} frame {i} state");
            assert_eq!(a, &want_a, "episode {e} frame {i} action");
        }

        // Video: the episode's first frame is a key frame, and every frame decodes close to the
        // camera frame nearest to its grid time; depth PNGs equal the recorded depth.
        let depth = batch
            .column_by_name("observation.images.front_depth")
            .unwrap()
            .as_struct()
            .column_by_name("bytes")
            .unwrap()
            .as_binary::<i32>()
            .clone();
        for track in &tracks {
            assert!(
                track.sync.contains(&video_frame),
                "key frame at episode start"
            );
        }
        let recorded: Vec<Vec<_>> = cameras
            .iter()
            .map(|cam| {
                let mut f: Vec<_> = steps
                    .iter()
                    .flat_map(|st| st.frames.iter().filter(|f| f.frame.camera == *cam))
                    .cloned()
                    .collect();
                f.dedup_by_key(|f| f.frame.stamp_ns);
                f
            })
            .collect();
        for i in 0..n {
            let t = t0 + grid_offset_ns(i as u64, 30);
            for (c, cam) in cameras.iter().enumerate() {
                // The recorded frame nearest to the grid time (the earlier one on a tie).
                let src = recorded[c]
                    .iter()
                    .min_by_key(|f| (f.frame.stamp_ns.abs_diff(t), f.frame.stamp_ns > t))
                    .unwrap();
                let (w, h, rgb) = &decoded[c][video_frame + i];
                assert_eq!((*w, *h), (160, 120));
                let p = psnr(rgb, &src.frame.color);
                assert!(p > PSNR_FLOOR_DB, "{cam} episode {e} frame {i}: {p:.1} dB");
                if *cam == "front" {
                    let png = image::load_from_memory(depth.value(i)).unwrap().to_luma16();
                    assert_eq!(png.as_raw(), &src.frame.depth_mm, "depth frame {i}");
                }
            }
        }
        global += n as i64;
        video_frame += n;
    }
    assert_eq!(info["total_frames"], global);
    for track in &tracks {
        // Constant frame rate: 90 kHz, 3000 ticks (1/30 s) per frame, last frame included.
        assert_eq!(track.timescale, 90_000);
        assert_eq!(track.durations, vec![3000; video_frame]);
    }
    let spans = ep
        .column_by_name("videos/observation.images.front/from_timestamp")
        .unwrap()
        .as_primitive::<arrow_array::types::Float64Type>()
        .values()
        .to_vec();
    assert_eq!(spans[0], 0.0);
    assert_eq!(spans[1], column_i64(ep, "length")[0] as f64 / 30.0);

    let stats = json(&out.join("meta/stats.json"));
    let all_state: Vec<f32> = data
        .iter()
        .flat_map(|b| column_vectors(b, "observation.state"))
        .map(|s| s[0])
        .collect();
    let mean = all_state.iter().map(|&v| f64::from(v)).sum::<f64>() / all_state.len() as f64;
    let got = stats["observation.state"]["mean"][0].as_f64().unwrap();
    assert!((got - mean).abs() < 1e-9, "{got} vs {mean}");
    assert!(stats["observation.images.front"]["mean"][0][0][0].is_f64());
    assert_eq!(stats["observation.state"]["count"][0], global);
}

#[test]
fn append_adds_episodes_in_new_files_and_keeps_indices_contiguous() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    record_session(&a, 1, 0.6);
    record_session(&b, 2, 0.6);
    let out = tmp.path().join("dataset");
    // A build left by a killed export (no such process) is removed by the next export.
    let stale = tmp.path().join(".dataset.partial-4000000000");
    std::fs::create_dir_all(stale.join("meta")).unwrap();
    export(&[a], &out, &all_episodes(), &mut |_| {}).unwrap();
    assert!(!stale.exists());
    let first_data = std::fs::read(out.join(data_file(0))).unwrap();
    let append = ExportOptions {
        append: true,
        ..all_episodes()
    };
    let report = export(&[b], &out, &append, &mut |_| {}).unwrap();
    assert_eq!((report.episodes_added, report.total_episodes), (2, 3));
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    assert_eq!(std::fs::read(out.join(data_file(0))).unwrap(), first_data);
    let info = json(&out.join("meta/info.json"));
    assert_eq!(info["total_episodes"], 3);
    assert_eq!(info["total_tasks"], 1);
    let episodes = read_table(&out.join("meta/episodes/chunk-000/file-000.parquet")).unwrap();
    let all: Vec<i64> = episodes
        .iter()
        .flat_map(|b| column_i64(b, "episode_index"))
        .collect();
    assert_eq!(all, [0, 1, 2]);
    let files: Vec<i64> = episodes
        .iter()
        .flat_map(|b| column_i64(b, "data/file_index"))
        .collect();
    assert_eq!(files, [0, 1, 1]);
    let new = read_table(&out.join(data_file(1))).unwrap();
    let from = column_i64(&new[0], "index")[0];
    let lengths: Vec<i64> = episodes
        .iter()
        .flat_map(|b| column_i64(b, "length"))
        .collect();
    assert_eq!(from, lengths[0]);
    assert_eq!(info["total_frames"], lengths.iter().sum::<i64>());
    let track = read_mp4(&out.join(video_file("observation.images.front", 1)));
    assert_eq!(track.samples.len() as i64, lengths[1] + lengths[2]);
    assert_eq!(track.sync[..2], [0, lengths[1] as usize]);
}

#[test]
fn bad_input_is_refused_by_name_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("session");
    record_session(&session, 1, 0.4);
    let out = tmp.path().join("dataset");
    let message = |r: Result<_, ExportError>| match r {
        Ok(_) => panic!("export should have failed"),
        Err(e) => e.to_string(),
    };

    // Only unsuccessful episodes (0.4 s is too short to stack anything).
    let m = message(export(
        std::slice::from_ref(&session),
        &out,
        &ExportOptions::default(),
        &mut |_| {},
    ));
    assert!(m.contains("session") && m.contains("--episodes all"), "{m}");

    // A session directory without episodes.
    let empty = tmp.path().join("empty");
    Session::create(&empty).unwrap();
    let m = message(export(
        std::slice::from_ref(&empty),
        &out,
        &all_episodes(),
        &mut |_| {},
    ));
    assert!(m.contains("empty") && m.contains("no episodes"), "{m}");

    // A camera no episode has.
    let cams = ExportOptions {
        cameras: Some(vec!["top".into()]),
        ..all_episodes()
    };
    let m = message(export(
        std::slice::from_ref(&session),
        &out,
        &cams,
        &mut |_| {},
    ));
    assert!(
        m.contains("episode_000000.mcap") && m.contains("`top`"),
        "{m}"
    );

    // An output that cannot be created (its parent is a file).
    let file = tmp.path().join("file");
    std::fs::write(&file, b"x").unwrap();
    let m = message(export(
        std::slice::from_ref(&session),
        &file.join("dataset"),
        &all_episodes(),
        &mut |_| {},
    ));
    assert!(m.contains("file"), "{m}");

    // An existing output without --append, and --append without one.
    std::fs::create_dir(&out).unwrap();
    let m = message(export(
        std::slice::from_ref(&session),
        &out,
        &all_episodes(),
        &mut |_| {},
    ));
    assert!(m.contains("already exists"), "{m}");
    std::fs::remove_dir(&out).unwrap();
    let append = ExportOptions {
        append: true,
        ..all_episodes()
    };
    let m = message(export(&[session], &out, &append, &mut |_| {}));
    assert!(m.contains("--append"), "{m}");

    assert!(!out.exists());
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}
