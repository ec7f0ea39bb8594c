//! `geomvla train` refuses bad input with an error naming the file, and leaves nothing that
//! looks like a finished checkpoint: an empty session directory, episodes without a view the
//! preset needs, `--init` from another preset or from a w/o-motion checkpoint for the full
//! model, `--fine-patches` on an `--init` checkpoint, `--trajectory frozen` without a stage-one
//! run or in the semantic stage, a corrupt SpatialTrackerV2 `.npz`.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use clap::Parser;
use geomvla_app::commands::train::{TrainArgs, run};

mod train_common;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: TrainArgs,
}

fn train(words: &[&str]) -> String {
    let cli = Cli::try_parse_from(std::iter::once("train").chain(words.iter().copied())).unwrap();
    format!("{:#}", run(cli.args).unwrap_err())
}

fn no_checkpoint(out: &Path) {
    for f in ["config.json", "model.safetensors", "training.json"] {
        assert!(
            !out.join(f).exists(),
            "{} was written",
            out.join(f).display()
        );
    }
}

#[test]
fn bad_training_input_is_named_and_writes_no_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = out.to_str().unwrap();

    // An empty session directory.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = train(&[
        "--stage",
        "traj",
        "--data",
        empty.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert!(e.contains(empty.to_str().unwrap()), "{e}");
    no_checkpoint(&out);

    // Episodes without the views the preset needs (`real_world` wants cam_high, …).
    let session = tmp.path().join("session");
    let episode = train_common::record_small_episode(&session, 1);
    let s = session.to_str().unwrap();
    let e = train(&[
        "--stage",
        "policy",
        "--preset",
        "real_world",
        "--data",
        s,
        "--out",
        o,
    ]);
    assert!(
        e.contains(episode.to_str().unwrap()) && e.contains("cam_high"),
        "{e}"
    );
    no_checkpoint(&out);

    // --init from another preset.
    let tiny = tmp.path().join("tiny");
    geomvla_model::checkpoint::init_random("tiny", 0, &tiny).unwrap();
    let e = train(&[
        "--stage",
        "policy",
        "--init",
        tiny.to_str().unwrap(),
        "--preset",
        "sim",
        "--data",
        s,
        "--out",
        o,
    ]);
    assert!(
        e.contains("config.json") && e.contains("`tiny`") && e.contains("`sim`"),
        "{e}"
    );
    no_checkpoint(&out);

    // --init from a w/o-motion checkpoint (no trajectory denoiser) for the full model.
    let wo = tmp.path().join("tiny_wo");
    let cfg = geomvla_model::config::GeomVlaConfig::preset("tiny")
        .unwrap()
        .with_ablation(geomvla_model::config::Ablation::WithoutMotion);
    geomvla_model::checkpoint::init_random_config(&cfg, 0, &wo).unwrap();
    let e = train(&[
        "--stage",
        "policy",
        "--init",
        wo.to_str().unwrap(),
        "--data",
        s,
        "--out",
        o,
    ]);
    assert!(
        e.contains("config.json")
            && e.contains("no trajectory denoiser")
            && e.contains("--ablation without_motion"),
        "{e}"
    );
    no_checkpoint(&out);

    // A finer patch grid for a checkpoint whose weights have the preset's.
    let e = train(&[
        "--stage",
        "policy",
        "--init",
        tiny.to_str().unwrap(),
        "--fine-patches",
        "--data",
        s,
        "--out",
        o,
    ]);
    assert!(
        e.contains("--fine-patches") && e.contains(tiny.to_str().unwrap()),
        "{e}"
    );
    no_checkpoint(&out);

    // A frozen trajectory denoiser with none from stage one to keep, or in the semantic
    // stage, which trains none.
    for (stage, why) in [("policy", "--init"), ("semantic", "`semantic` stage")] {
        let e = train(&[
            "--stage",
            stage,
            "--preset",
            "tiny",
            "--trajectory",
            "frozen",
            "--data",
            s,
            "--out",
            o,
        ]);
        assert!(e.contains("--trajectory frozen") && e.contains(why), "{e}");
        no_checkpoint(&out);
    }

    // A corrupt pseudo-label file.
    let labels = tmp.path().join("labels");
    let stem = episode.file_stem().unwrap().to_str().unwrap();
    std::fs::create_dir_all(labels.join(stem)).unwrap();
    let bad = labels.join(stem).join("frame_000000_result.npz");
    std::fs::write(&bad, b"PK\x03\x04 this is not a zip archive").unwrap();
    let e = train(&[
        "--stage",
        "traj",
        "--preset",
        "tiny",
        "--tracks",
        "spatialtracker",
        "--tracks-dir",
        labels.to_str().unwrap(),
        "--data",
        s,
        "--out",
        o,
    ]);
    assert!(e.contains(bad.to_str().unwrap()), "{e}");
    no_checkpoint(&out);
}
