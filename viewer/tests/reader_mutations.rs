//! The model-side readers on damaged input, with the recorder's mutation harness: a
//! checkpoint's `config.json` and `model.safetensors`, and SpatialTrackerV2 `.npz`
//! pseudo-labels, each read with no panic, no allocation over 1 GiB and no case over 10 s,
//! giving a value or an error that names the file.
//!
//! The long run: `GEOMVLA_MUTATION_CASES=100000 cargo test -p geomvla-viewer --test reader_mutations -- --ignored --nocapture`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

#[path = "../../recorder/tests/mutation/mod.rs"]
mod mutation;

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use geomvla_viewer::model::checkpoint::{self, CONFIG_FILE, WEIGHTS_FILE};
use geomvla_viewer::training_samples::npz_tracks::read_labels;
use mutation::{BoundedAlloc, Reader, long_run as long_run_of, seeded};

#[global_allocator]
static ALLOC: BoundedAlloc = BoundedAlloc;

/// Cases per reader in `cargo test`.
const CASES: u64 = 300;
const POINTS: usize = 16;
const HORIZON: usize = 3;

/// A tiny checkpoint in `dir`, with one file of it replaced by the mutated bytes per case.
fn checkpoint_reader(dir: &Path, file: &'static str, name: &'static str) -> Reader {
    let ckpt = dir.join(format!("ckpt-{name}"));
    checkpoint::init_random("tiny", 7, &ckpt).unwrap();
    let original = std::fs::read(ckpt.join(file)).unwrap();
    Reader {
        name,
        original,
        fields: Vec::new(),
        must_name: file,
        read: Box::new(move |b| {
            std::fs::write(ckpt.join(file), b).unwrap();
            checkpoint::load(&ckpt, &Device::Cpu)
                .map(drop)
                .map_err(|e| e.to_string())
        }),
    }
}

/// Labels of `POINTS` anchors over `HORIZON` steps as the tracker writes them.
fn labels(path: &Path) -> Vec<u8> {
    let cpu = &Device::Cpu;
    let t = HORIZON + 1;
    let coords: Vec<f32> = (0..t * POINTS * 3).map(|i| i as f32 * 0.01).collect();
    let coords = Tensor::from_vec(coords, (t, POINTS, 3), cpu).unwrap();
    let visibs = Tensor::ones((t, POINTS, 1), candle_core::DType::U8, cpu).unwrap();
    let confs = Tensor::ones((t, POINTS), candle_core::DType::F64, cpu).unwrap();
    Tensor::write_npz(
        &[("coords", &coords), ("visibs", &visibs), ("confs", &confs)],
        path,
    )
    .unwrap();
    std::fs::read(path).unwrap()
}

fn readers(dir: &Path) -> Vec<Reader> {
    let npz: PathBuf = dir.join("frame_000000_result.npz");
    let original = labels(&npz);
    vec![
        checkpoint_reader(dir, CONFIG_FILE, "checkpoint config.json"),
        checkpoint_reader(dir, WEIGHTS_FILE, "checkpoint model.safetensors"),
        Reader {
            name: "SpatialTrackerV2 .npz",
            original,
            fields: Vec::new(),
            must_name: "frame_000000_result.npz",
            read: Box::new(move |b| {
                std::fs::write(&npz, b).unwrap();
                read_labels(&npz, POINTS, HORIZON)
                    .map(drop)
                    .map_err(|e| e.to_string())
            }),
        },
    ]
}

/// The seeded set: each reader survives 300 mutations and refuses at least some of them.
#[test]
fn every_model_reader_survives_the_seeded_mutations() {
    let dir = tempfile::tempdir().unwrap();
    seeded(readers(dir.path()), CASES);
}

/// The long run: `GEOMVLA_MUTATION_CASES` cases per reader (default 100,000), printing cases/s.
#[test]
#[ignore = "long run: GEOMVLA_MUTATION_CASES=100000 cargo test -p geomvla-viewer --test reader_mutations -- --ignored --nocapture"]
fn long_run() {
    let dir = tempfile::tempdir().unwrap();
    long_run_of(readers(dir.path()));
}
