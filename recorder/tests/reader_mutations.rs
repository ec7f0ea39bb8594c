//! Every reader of the recorder on damaged input: a seeded set of mutated copies of a real
//! episode file, station TOML, rig TOML, a session's `index.jsonl` and URDF, each read with no panic, no allocation over
//! 1 GiB and no case over 10 s, giving either a value or an error that names the file. The
//! episode cases open the file, read every step and every message, verify the chunks and run
//! `recover` on it.
//!
//! The long run (at least 100,000 cases per reader; prints cases/s and any failure's seed):
//! `GEOMVLA_MUTATION_CASES=100000 cargo test -p geomvla-recorder --test reader_mutations -- --ignored --nocapture`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod episode_fixture;
mod mutation;

use std::path::Path;

use episode_fixture::*;
use geomvla_recorder::devices::dynamixel::RigConfig;
use geomvla_recorder::episode::{
    EpisodeReader, EpisodeWriter, Health, IndexEntry, Session, WriterOptions, recover,
};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::kinematics::ArmModel;
use mutation::{BoundedAlloc, Reader, long_run as long_run_of, mcap_length_fields, seeded};

#[global_allocator]
static ALLOC: BoundedAlloc = BoundedAlloc;

/// Cases per reader in `cargo test`.
const CASES: u64 = 300;

const RIG: &str = include_str!("../../assets/rig/aloha2_right.toml");

/// A short synthetic episode (two cameras, small frames, ticks and frames over 1.2 s) written
/// by the real writer with small chunks, so that mutations hit many records.
fn episode_bytes(dir: &Path) -> Vec<u8> {
    let path = dir.join("episode_000000.mcap");
    let cams = &CAMERAS[..2];
    let mut w = EpisodeWriter::create(
        &path,
        meta(0, cams, 32, 24, true),
        &[],
        WriterOptions {
            chunk_size: 16 << 10,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let wait = |w: &EpisodeWriter| {
        while !w.has_room() {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    };
    for k in 0..60 {
        wait(&w);
        assert!(w.record_tick(tick(k)).unwrap());
        if k % 5 < 3 {
            for (c, cam) in cams.iter().enumerate() {
                wait(&w);
                assert!(
                    w.record_frame(frame(cam, c, k * 3 / 5, 32, 24, true))
                        .unwrap()
                );
            }
        }
    }
    w.finish(true, None).unwrap();
    std::fs::read(&path).unwrap()
}

/// Writes `bytes` as `name` in `dir` and reads it as an episode the way `inspect`, `replay`,
/// training and `inspect --recover` do.
fn read_episode(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), String> {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    let text = |e: geomvla_recorder::episode::EpisodeError| e.to_string();
    let reader = EpisodeReader::open(&path).map_err(text)?;
    for s in reader.steps() {
        s.map_err(text)?;
    }
    for m in reader.messages() {
        m.map_err(text)?;
    }
    reader.verify().map_err(text)?;
    let out = dir.join("recovered.mcap");
    let _ = std::fs::remove_file(&out);
    recover(&path, &out).map_err(text)?;
    Ok(())
}

/// A session index of two episodes, as the recorder writes it.
fn index_bytes() -> Vec<u8> {
    let ticks: Vec<u64> = (0..50).map(|k| T0 + k * TICK_NS).collect();
    let health = Health::from_stamps(&ticks, 50.0, &Default::default(), 30.0, 0);
    let mut text = String::new();
    for n in 0..2 {
        let entry = IndexEntry {
            episode: n,
            file: Session::file_name(n),
            task: "stack_blocks".into(),
            instruction: "stack the red block on the blue block".into(),
            success: n == 0,
            duration_s: 1.0,
            health: health.clone(),
            error: (n == 1).then(|| "disk full".to_string()),
        };
        text += &serde_json::to_string(&entry).unwrap();
        text.push('\n');
    }
    text.into_bytes()
}

fn readers(dir: &Path) -> Vec<Reader> {
    let episode = episode_bytes(dir);
    let fields = mcap_length_fields(&episode);
    assert!(fields.len() > 20, "{} length fields", fields.len());
    let d = dir.to_path_buf();
    let d2 = dir.to_path_buf();
    let d3 = dir.to_path_buf();
    vec![
        Reader {
            name: "episode (MCAP)",
            original: episode,
            fields,
            must_name: "damaged.mcap",
            read: Box::new(move |b| read_episode(&d, "damaged.mcap", b)),
        },
        Reader {
            name: "station TOML",
            original: geomvla_assets::ALOHA2_SIM_STATION.as_bytes().to_vec(),
            fields: Vec::new(),
            must_name: "station.toml",
            read: Box::new(|b| {
                StationConfig::from_toml_str(&String::from_utf8_lossy(b), "station.toml", None)
                    .map(drop)
                    .map_err(|e| e.to_string())
            }),
        },
        Reader {
            name: "rig TOML",
            original: RIG.as_bytes().to_vec(),
            fields: Vec::new(),
            must_name: "rig.toml",
            read: Box::new(move |b| {
                let path = d2.join("rig.toml");
                std::fs::write(&path, b).unwrap();
                RigConfig::load(&path).map(drop).map_err(|e| e.to_string())
            }),
        },
        Reader {
            name: "session index.jsonl",
            original: index_bytes(),
            fields: Vec::new(),
            must_name: "index.jsonl",
            read: Box::new(move |b| {
                let session = d3.join("session");
                std::fs::create_dir_all(&session).unwrap();
                std::fs::write(session.join("index.jsonl"), b).unwrap();
                let s = Session::open(&session).map_err(|e| e.to_string())?;
                s.unindexed().map_err(|e| e.to_string())?;
                s.next_episode().map(drop).map_err(|e| e.to_string())
            }),
        },
        Reader {
            name: "URDF",
            original: geomvla_assets::VX300S_URDF.as_bytes().to_vec(),
            fields: Vec::new(),
            must_name: "vx300s.urdf",
            read: Box::new(|b| {
                ArmModel::from_urdf_str(&String::from_utf8_lossy(b), "vx300s.urdf")
                    .map(drop)
                    .map_err(|e| e.to_string())
            }),
        },
    ]
}

/// The seeded set: every reader survives 300 mutations, and refuses most of them (a
/// mutation harness whose cases all parse would be testing nothing).
#[test]
fn every_reader_survives_the_seeded_mutations() {
    let dir = tempfile::tempdir().unwrap();
    seeded(readers(dir.path()), CASES);
}

/// A chunk whose uncompressed size field is flipped to a huge value is refused before the
/// mcap crate allocates it (the crate trusts the field).
#[test]
fn a_huge_chunk_size_field_is_refused_not_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = episode_bytes(dir.path());
    let fields = mcap_length_fields(&bytes);
    // The first chunk's uncompressed size: the field after a chunk record's length.
    let chunk = bytes
        .iter()
        .enumerate()
        .skip(8)
        .find(|(i, b)| **b == 0x06 && fields.iter().any(|f| f.start == i + 1))
        .map(|(i, _)| i)
        .unwrap();
    let size = chunk + 9 + 16;
    bytes[size..size + 8].copy_from_slice(&(3u64 << 50).to_le_bytes());
    let err = read_episode(dir.path(), "damaged.mcap", &bytes).unwrap_err();
    assert!(
        err.contains("damaged.mcap") && err.contains("uncompressed bytes"),
        "{err}"
    );
}

/// The long run: `GEOMVLA_MUTATION_CASES` cases per reader (default 100,000), printing cases/s.
#[test]
#[ignore = "long run: GEOMVLA_MUTATION_CASES=100000 cargo test -p geomvla-recorder --test reader_mutations -- --ignored --nocapture"]
fn long_run() {
    let dir = tempfile::tempdir().unwrap();
    long_run_of(readers(dir.path()));
}
