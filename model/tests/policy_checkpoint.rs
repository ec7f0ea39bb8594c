//! Checkpoint directories: save → load reproduces the step output exactly, the `trained` flag,
//! and clear errors for weights that do not fit the configuration.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use candle_core::Device;
use geomvla_model::checkpoint::{
    self, CONFIG_FILE, CheckpointConfig, init_random, load, read_config,
};
use geomvla_model::config::GeomVlaConfig;
use policy_common::tiny_observation;

fn write_config(dir: &std::path::Path, cfg: &CheckpointConfig) {
    std::fs::write(
        dir.join(CONFIG_FILE),
        serde_json::to_string_pretty(cfg).unwrap(),
    )
    .unwrap();
}

#[test]
fn save_then_load_gives_the_identical_step_output() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = init_random("tiny", 11, dir.path()).unwrap();
    assert_eq!(cfg, GeomVlaConfig::preset("tiny").unwrap());
    let (built, _) = checkpoint::random_weights(&cfg, 11, &Device::Cpu).unwrap();
    let loaded = load(dir.path(), &Device::Cpu).unwrap();
    assert!(!loaded.trained);
    assert_eq!(loaded.config, cfg);
    assert!(loaded.model.tokenizer().is_fallback());
    let obs = tiny_observation();
    let a = built.step(&obs, 3).unwrap();
    let b = loaded.model.step(&obs, 3).unwrap();
    assert_eq!(a.actions, b.actions);
    assert_eq!(a.trajectories, b.trajectories);
    assert_eq!(a.scene_tokens, b.scene_tokens);
    // A second init with the same seed writes the same weights.
    let dir2 = tempfile::tempdir().unwrap();
    init_random("tiny", 11, dir2.path()).unwrap();
    let w1 = std::fs::read(dir.path().join(checkpoint::WEIGHTS_FILE)).unwrap();
    let w2 = std::fs::read(dir2.path().join(checkpoint::WEIGHTS_FILE)).unwrap();
    assert_eq!(w1, w2);
}

#[test]
fn mismatched_weights_are_named() {
    let dir = tempfile::tempdir().unwrap();
    init_random("tiny", 1, dir.path()).unwrap();
    let original = read_config(dir.path()).unwrap();

    // Another width for the action denoiser: a shape mismatch naming an action tensor.
    let mut wider = original.clone();
    wider.model.action.hidden_dim = 64;
    wider.model.action.ffn_dim = 128;
    write_config(dir.path(), &wider);
    let e = load(dir.path(), &Device::Cpu).unwrap_err().to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("shape mismatch for action."),
        "{e}"
    );
    assert!(e.contains("`tiny` configuration"), "{e}");

    // The config asks for a joint-angle denoiser the file does not have: the missing tensor.
    let with_joint = CheckpointConfig {
        model: original.model.clone().with_joint_angles(),
        ..original.clone()
    };
    write_config(dir.path(), &with_joint);
    let e = load(dir.path(), &Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("joint."), "{e}");

    // Weights of a model with the joint head, config without: the unused tensors are named.
    let dir2 = tempfile::tempdir().unwrap();
    checkpoint::init_random_config(&with_joint.model, 1, dir2.path()).unwrap();
    write_config(dir2.path(), &original);
    let e = load(dir2.path(), &Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("not part of") && e.contains("joint."), "{e}");

    // Broken JSON and an unknown preset field value name the file.
    std::fs::write(dir.path().join(CONFIG_FILE), "{ \"trained\": true }").unwrap();
    let e = load(dir.path(), &Device::Cpu).unwrap_err().to_string();
    assert!(
        e.contains("config.json") && e.contains("not a GeomVLA configuration"),
        "{e}"
    );
    let e = load(&dir.path().join("nope"), &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.json"), "{e}");
}

#[test]
fn florence2_weights_and_tokenizer_come_from_the_hugging_face_files() {
    let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let hf = fixtures.join("florence2_tiny.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    checkpoint::init_with_florence2(
        &cfg,
        5,
        &hf,
        Some(&fixtures.join("florence2_tokenizer.json")),
        dir.path(),
    )
    .unwrap();
    let ours =
        candle_core::safetensors::load(dir.path().join(checkpoint::WEIGHTS_FILE), &Device::Cpu)
            .unwrap();
    let theirs = candle_core::safetensors::load(&hf, &Device::Cpu).unwrap();
    let name = "language_model.model.encoder.layers.0.self_attn.q_proj.weight";
    let a = ours[&format!("florence2.{name}")]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let b = theirs[name]
        .to_dtype(candle_core::DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(a, b);
    let loaded = load(dir.path(), &Device::Cpu).unwrap();
    assert!(!loaded.model.tokenizer().is_fallback());
    let p = loaded.model.step(&tiny_observation(), 0).unwrap();
    assert!(p.tokenizer.contains("tokenizer.json"));
    // A Florence-2 file of another size is refused, naming the tensor.
    let big = GeomVlaConfig::preset("tiny").unwrap();
    let mut big = big;
    big.florence2.text.encoder_ffn_dim = 96;
    let e =
        checkpoint::init_with_florence2(&big, 5, &hf, None, tempfile::tempdir().unwrap().path())
            .unwrap_err()
            .to_string();
    assert!(
        e.contains("florence2_tiny.safetensors") && e.contains("fc1"),
        "{e}"
    );
}
