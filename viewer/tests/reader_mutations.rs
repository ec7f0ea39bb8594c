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
use mutation::{BoundedAlloc, RunReport, run};

#[global_allocator]
static ALLOC: BoundedAlloc = BoundedAlloc;

/// Cases per reader in `cargo test`.
const CASES: u64 = 300;
const POINTS: usize = 16;
const HORIZON: usize = 3;

/// Reads mutated bytes: `Ok`, or the reader's error message.
type ReadFn = Box<dyn FnMut(&[u8]) -> Result<(), String>>;

/// A reader: its file's original bytes, the name its errors must carry, and the read.
struct Reader {
    name: &'static str,
    original: Vec<u8>,
    must_name: &'static str,
    read: ReadFn,
}

/// A tiny checkpoint in `dir`, with one file of it replaced by the mutated bytes per case.
fn checkpoint_reader(dir: &Path, file: &'static str, name: &'static str) -> Reader {
    let ckpt = dir.join(format!("ckpt-{name}"));
    checkpoint::init_random("tiny", 7, &ckpt).unwrap();
    let original = std::fs::read(ckpt.join(file)).unwrap();
    Reader {
        name,
        original,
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

fn check(name: &str, report: &RunReport) {
    assert!(
        report.failures.is_empty(),
        "{name}: {} of {} cases failed:\n{}",
        report.failures.len(),
        report.cases,
        report.failures.join("\n")
    );
}

/// The seeded set: each reader survives 300 mutations and refuses at least some of them.
#[test]
fn every_model_reader_survives_the_seeded_mutations() {
    let dir = tempfile::tempdir().unwrap();
    for mut r in readers(dir.path()) {
        (r.read)(&r.original).unwrap_or_else(|e| panic!("{}: the original fails: {e}", r.name));
        let report = run(&r.original, &Vec::new(), 0, CASES, r.must_name, &mut r.read);
        check(r.name, &report);
        assert!(
            report.accepted < report.cases,
            "{}: every mutation was accepted",
            r.name
        );
    }
}

/// The long run: `GEOMVLA_MUTATION_CASES` cases per reader (default 100,000), printing cases/s.
#[test]
#[ignore = "long run: GEOMVLA_MUTATION_CASES=100000 cargo test -p geomvla-viewer --test reader_mutations -- --ignored --nocapture"]
fn long_run() {
    let cases = std::env::var("GEOMVLA_MUTATION_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let dir = tempfile::tempdir().unwrap();
    let mut failed = Vec::new();
    for mut r in readers(dir.path()) {
        let report = run(
            &r.original,
            &Vec::new(),
            1 << 32,
            cases,
            r.must_name,
            &mut r.read,
        );
        println!(
            "{}: {} cases in {:.1} s ({:.0} cases/s), {} accepted, {} failures",
            r.name,
            report.cases,
            report.elapsed.as_secs_f64(),
            report.rate(),
            report.accepted,
            report.failures.len()
        );
        for f in report.failures.iter().take(20) {
            println!("  {f}");
        }
        if !report.failures.is_empty() {
            failed.push(r.name);
        }
    }
    assert!(failed.is_empty(), "failures in {failed:?}");
}
