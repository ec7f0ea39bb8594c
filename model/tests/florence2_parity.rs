//! Numeric parity of the candle Florence-2 encoder with the `transformers` reference on a seeded
//! random tiny model (fixtures written by `model/tools/florence2_reference.py`, committed so this
//! runs without Python), plus the loader's name/shape contract for the released base/large
//! checkpoints.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use geomvla_model::florence2::{
    Florence2Config, Florence2LoadError, encoder_tensor_names, load_encoder,
    load_encoder_trainable, load_tokenizer, preprocess_image, tokenize,
};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn reference() -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture("florence2_tiny_io.safetensors"), &Device::Cpu)
        .expect("reference outputs")
}

/// `max |a − b| / max |b|`.
fn rel_err(ours: &Tensor, theirs: &Tensor) -> f32 {
    assert_eq!(ours.dims(), theirs.dims());
    let diff = (ours - theirs).unwrap().abs().unwrap().max_all().unwrap();
    let scale = theirs.abs().unwrap().max_all().unwrap();
    diff.to_scalar::<f32>().unwrap() / scale.to_scalar::<f32>().unwrap()
}

#[test]
fn preprocessing_matches_the_florence2_processor() {
    let io = reference();
    let rgb = io["image_rgb8"]
        .flatten_all()
        .unwrap()
        .to_vec1::<u8>()
        .unwrap();
    let (h, w, _) = io["image_rgb8"].dims3().unwrap();
    let ours = preprocess_image(&rgb, w as u32, h as u32, 192, &Device::Cpu).unwrap();
    let theirs = io["pixel_values"].squeeze(0).unwrap();
    let diff = (ours - &theirs).unwrap().abs().unwrap().max_all().unwrap();
    // Exact u8 resampling: only f32 rounding of the normalisation remains.
    assert!(diff.to_scalar::<f32>().unwrap() < 1e-5);
}

#[test]
fn tiny_model_matches_the_reference_at_every_stage() {
    let dev = Device::Cpu;
    let cfg = Florence2Config::tiny();
    let enc = load_encoder(fixture("florence2_tiny.safetensors"), &cfg, &dev).unwrap();
    let io = reference();
    let pixels = &io["pixel_values"];
    let features = enc.vision_features(pixels).unwrap();
    let e = rel_err(&features, &io["vision_features"]);
    eprintln!("vision features: rel err {e:.2e}");
    assert!(e < 1e-4, "vision features rel err {e}");
    let image_tokens = enc.encode_image(pixels).unwrap();
    let e = rel_err(&image_tokens, &io["image_tokens"]);
    eprintln!("image tokens: rel err {e:.2e}");
    assert!(e < 1e-4, "image tokens rel err {e}");
    let ids = io["input_ids"].to_dtype(DType::U32).unwrap();
    let text = enc.embed_text(&ids).unwrap();
    assert_eq!(rel_err(&text, &io["text_embeds"]), 0.0);
    let out = enc.encode(&image_tokens, &text).unwrap();
    assert_eq!(out.dims(), &[1, 37 + 21, 32]);
    let e = rel_err(&out, &io["encoder_output"]);
    eprintln!("encoder output: rel err {e:.2e}");
    assert!(e < 1e-4, "encoder output rel err {e}");
}

#[test]
fn padded_batch_matches_the_reference_attention_mask() {
    let dev = Device::Cpu;
    let cfg = Florence2Config::tiny();
    let enc = load_encoder(fixture("florence2_tiny.safetensors"), &cfg, &dev).unwrap();
    let io = reference();
    let image = enc.encode_image(&io["pixel_values"]).unwrap();
    let image = Tensor::cat(&[&image, &image], 0).unwrap();
    let ids = io["batch_input_ids"].to_dtype(DType::U32).unwrap();
    let text = enc.embed_text(&ids).unwrap();
    let out = enc
        .encode_masked(&image, &text, &io["batch_text_mask"])
        .unwrap();
    let e = rel_err(&out, &io["batch_encoder_output"]);
    eprintln!("masked batch encoder output: rel err {e:.2e}");
    assert!(e < 1e-4, "masked batch rel err {e}");
    // The full-length row needs no mask: it equals the unmasked single-instruction encoding.
    let single = enc.encode(
        &image.narrow(0, 0, 1).unwrap(),
        &text.narrow(0, 0, 1).unwrap(),
    );
    let e = rel_err(&out.narrow(0, 0, 1).unwrap(), &single.unwrap());
    assert!(e < 1e-6, "{e}");
}

#[test]
fn gradients_match_the_reference_backward_pass() {
    let dev = Device::Cpu;
    let cfg = Florence2Config::tiny();
    let (enc, varmap) =
        load_encoder_trainable(fixture("florence2_tiny.safetensors"), &cfg, &dev).unwrap();
    let io = reference();
    let ids = io["input_ids"].to_dtype(DType::U32).unwrap();
    let out = enc
        .encode(
            &enc.encode_image(&io["pixel_values"]).unwrap(),
            &enc.embed_text(&ids).unwrap(),
        )
        .unwrap();
    let readout = Tensor::arange(0f32, out.elem_count() as f32, &dev)
        .unwrap()
        .affine(0.1, 0.0)
        .unwrap()
        .sin()
        .unwrap()
        .reshape(out.shape())
        .unwrap();
    let grads = (out * readout)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let vars = varmap.data().lock().unwrap();
    let mut checked = 0;
    for (key, want) in io.iter().filter(|(k, _)| k.starts_with("grad.")) {
        let name = &key["grad.".len()..];
        let got = grads
            .get(vars[name].as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let e = rel_err(got, want);
        eprintln!("grad {name}: rel err {e:.2e}");
        assert!(e < 1e-4, "gradient of {name}: rel err {e}");
        checked += 1;
    }
    assert_eq!(checked, 10);
}

#[test]
fn tokenizer_json_gives_the_reference_ids() {
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("florence2_tiny_io.json")).unwrap())
            .unwrap();
    let tok = load_tokenizer(fixture("florence2_tokenizer.json")).unwrap();
    let enc = tok
        .encode(meta["instruction"].as_str().unwrap(), true)
        .unwrap();
    let want: Vec<u32> = meta["input_ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect();
    assert_eq!(enc.get_ids(), want.as_slice());
    let ids = tokenize(&tok, meta["instruction"].as_str().unwrap(), &Device::Cpu).unwrap();
    assert_eq!(ids.to_vec2::<u32>().unwrap(), vec![want]);
    let err = load_tokenizer(fixture("no_such_tokenizer.json")).unwrap_err();
    assert!(err.to_string().contains("no_such_tokenizer.json"));
}

#[test]
fn loader_reads_exactly_the_released_checkpoints_encoder_tensors() {
    let names: BTreeMap<String, BTreeMap<String, Vec<usize>>> =
        serde_json::from_str(&std::fs::read_to_string(fixture("florence2_names.json")).unwrap())
            .unwrap();
    for (which, cfg) in [
        ("base", Florence2Config::base()),
        ("large", Florence2Config::large()),
    ] {
        let mut reference = names[which].clone();
        // A fixed sinusoid table: recomputed rather than read.
        let temporal = reference
            .remove("visual_temporal_embed.pos_idx_to_embed")
            .expect("temporal table in the reference list");
        assert_eq!(temporal[1], *cfg.vision.dim_embed.last().unwrap());
        let ours: BTreeMap<String, Vec<usize>> = encoder_tensor_names(&cfg).into_iter().collect();
        assert_eq!(ours, reference, "{which}");
    }
}

#[test]
fn missing_or_misshapen_tensors_are_named_with_the_file() {
    let dev = Device::Cpu;
    let cfg = Florence2Config::tiny();
    let mut tensors =
        candle_core::safetensors::load(fixture("florence2_tiny.safetensors"), &dev).unwrap();
    let dir = tempfile::tempdir().unwrap();

    // The tied token table stored under the encoder's name still loads.
    let shared = tensors
        .remove("language_model.model.shared.weight")
        .unwrap();
    tensors.insert(
        "language_model.model.encoder.embed_tokens.weight".into(),
        shared,
    );
    let path = dir.path().join("alias.safetensors");
    candle_core::safetensors::save(&tensors, &path).unwrap();
    load_encoder(&path, &cfg, &dev).unwrap();

    let name = "vision_tower.blocks.2.1.channel_block.ffn.fn.net.fc1.weight";
    let removed = tensors.remove(name).unwrap();
    let path = dir.path().join("missing.safetensors");
    candle_core::safetensors::save(&tensors, &path).unwrap();
    let err = load_encoder(&path, &cfg, &dev).unwrap_err();
    assert!(matches!(err, Florence2LoadError::Missing { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains(name) && msg.contains("missing.safetensors"),
        "{msg}"
    );

    tensors.insert(name.into(), removed.narrow(0, 0, 10).unwrap());
    let path = dir.path().join("shape.safetensors");
    candle_core::safetensors::save(&tensors, &path).unwrap();
    let err = load_encoder(&path, &cfg, &dev).unwrap_err();
    assert!(matches!(err, Florence2LoadError::Shape { .. }), "{err}");
    assert!(err.to_string().contains("[96, 24]"), "{err}");

    let err = load_encoder(dir.path().join("absent.safetensors"), &cfg, &dev).unwrap_err();
    assert!(matches!(err, Florence2LoadError::Read { .. }), "{err}");
}
