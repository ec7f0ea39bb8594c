//! Numeric parity of the candle Florence-2 encoder and preprocessing with the `transformers`
//! reference (float64) and its Pillow-based image processor, on a seeded random tiny model and
//! three image shapes (fixtures written by `model/tools/florence2_reference.py`, committed so this
//! runs without Python), plus the loader's name/shape contract for the released base/large
//! checkpoints.
//!
//! Every comparison goes through [`compare`]; [`the_comparison_rejects_slightly_wrong_models`]
//! proves its tolerance is tight enough to catch a wrong LayerNorm epsilon or one weight off by
//! 0.1 % of its range.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use geomvla_model::florence2::{
    Florence2Config, Florence2Encoder, Florence2LoadError, encoder_tensor_names, load_encoder,
    load_encoder_trainable, load_tokenizer, preprocess_image, resize_bicubic_rgb8, tokenize,
};
use serde::Deserialize;

/// The forward stages compared, named as in the fixture (`{case}.{stage}`).
const STAGES: [&str; 3] = ["vision_features", "image_tokens", "encoder_output"];

/// Forward parity of the f32 candle model with the float64 reference. Measured: max|Δ|/max|ref|
/// ≤ 1.1e-6 and the worst element at 0.38 of this bound; a LayerNorm epsilon of 1e-6 instead of
/// 1e-5 moves the outputs by 6.7e-6…1.0e-5 of max|ref| (worst element ≥ 1.7 of the bound), so the
/// bound sits between the two (tests `the_comparison_rejects_slightly_wrong_models`).
const FORWARD: Tolerance = Tolerance {
    max_rel: 5e-6,
    atol: 2e-6,
    rtol: 2e-5,
};

/// Gradients sum over every token and position, so their f32 error is larger: measured
/// max|Δ|/max|ref| ≤ 9.9e-6, worst element at 0.31 of this bound.
const GRADIENT: Tolerance = Tolerance {
    max_rel: 3e-5,
    atol: 1e-5,
    rtol: 1e-4,
};

/// Bit-exact: preprocessing repeats the processor's integer and float steps.
const EXACT: Tolerance = Tolerance {
    max_rel: 0.0,
    atol: 0.0,
    rtol: 0.0,
};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// `florence2_tiny_io.json`: what the reference script ran.
#[derive(Debug, Deserialize)]
struct Meta {
    instruction: String,
    short_instruction: String,
    input_ids: Vec<u32>,
    short_input_ids: Vec<u32>,
    image_size: usize,
    cases: Vec<Case>,
    /// The image cases of the two-row masked batch, in order.
    batch: Vec<String>,
    mutants: Mutants,
    resize_cases: Vec<ResizeCase>,
    /// The image case the gradients were taken on.
    grad_case: String,
    /// The weights whose gradients are stored (`grad.{name}`).
    grad_names: Vec<String>,
    /// Package → version of the reference run (Pillow, transformers, torch, …).
    versions: BTreeMap<String, String>,
}

/// One input image, resized to `image_size²`.
#[derive(Debug, Deserialize)]
struct Case {
    name: String,
    height: usize,
    width: usize,
}

#[derive(Debug, Deserialize)]
struct Mutants {
    /// The image case whose stage outputs were recomputed with the wrong models.
    case: String,
}

/// A small Pillow resize next to the pass-order rule (`resize.{i}.{input,output}`).
#[derive(Debug, Deserialize)]
struct ResizeCase {
    width: usize,
    height: usize,
    out_width: usize,
    out_height: usize,
}

/// The committed reference: tensors and their description.
struct Reference {
    io: HashMap<String, Tensor>,
    meta: Meta,
}

impl Reference {
    fn load() -> Self {
        let io =
            candle_core::safetensors::load(fixture("florence2_tiny_io.safetensors"), &Device::Cpu)
                .expect("reference tensors");
        let json =
            std::fs::read_to_string(fixture("florence2_tiny_io.json")).expect("reference meta");
        let meta = serde_json::from_str(&json).expect("reference meta");
        Self { io, meta }
    }

    fn get(&self, key: &str) -> &Tensor {
        self.io
            .get(key)
            .unwrap_or_else(|| panic!("no `{key}` in the reference tensors"))
    }

    /// A u8 tensor's bytes, row-major.
    fn bytes(&self, key: &str) -> Vec<u8> {
        self.get(key)
            .flatten_all()
            .unwrap()
            .to_vec1::<u8>()
            .unwrap()
    }

    fn ids(&self, key: &str) -> Tensor {
        self.get(key).to_dtype(DType::U32).unwrap()
    }

    /// The processor's `(1, 3, S, S)` pixel values of an image case: its resized u8 image
    /// through the processor's per-level normalisation table (the script asserts that this is
    /// bit-exactly the processor output).
    fn pixels(&self, case: &str) -> Tensor {
        let key = format!("{case}.resized_rgb8");
        let (h, w, _) = self.get(&key).dims3().unwrap();
        let levels = self.bytes(&key);
        let table = self.get("normalize_table").to_vec2::<f32>().unwrap();
        let chw: Vec<f32> = (0..3)
            .flat_map(|c| {
                levels
                    .iter()
                    .skip(c)
                    .step_by(3)
                    .map(|&v| table[c][v as usize])
                    .collect::<Vec<_>>()
            })
            .collect();
        Tensor::from_vec(chw, (1, 3, h, w), &Device::Cpu).unwrap()
    }

    /// The tiny model the reference outputs were computed with.
    fn encoder(&self) -> Florence2Encoder {
        let cfg = Florence2Config::tiny();
        assert_eq!(
            cfg.image_size(),
            self.meta.image_size,
            "tiny preset vs fixture image size"
        );
        load_encoder(fixture("florence2_tiny.safetensors"), &cfg, &Device::Cpu).unwrap()
    }
}

/// Stage outputs of candle for `(B, 3, S, S)` pixels and `(B, L)` ids, keyed like [`STAGES`];
/// `text_mask` selects [`Florence2Encoder::encode_masked`].
fn stage_outputs(
    enc: &Florence2Encoder,
    pixels: &Tensor,
    ids: &Tensor,
    text_mask: Option<&Tensor>,
) -> BTreeMap<&'static str, Tensor> {
    let features = enc.vision_features(pixels).unwrap();
    let tokens = enc.encode_image(pixels).unwrap();
    let text = enc.embed_text(ids).unwrap();
    let out = match text_mask {
        Some(mask) => enc.encode_masked(&tokens, &text, mask),
        None => enc.encode(&tokens, &text),
    }
    .unwrap();
    BTreeMap::from([(STAGES[0], features), (STAGES[1], tokens), (STAGES[2], out)])
}

/// Parity bounds, relative to the reference's scale `max|ref|`: every element must satisfy
/// `|ours − ref| ≤ atol·max|ref| + rtol·|ref|` (so small-valued regions count), and
/// `max|ours − ref| ≤ max_rel·max|ref|`.
#[derive(Clone, Copy, Debug)]
struct Tolerance {
    max_rel: f64,
    atol: f64,
    rtol: f64,
}

/// How far a tensor is from its reference, as [`compare`] measures it.
#[derive(Clone, Copy, Debug)]
struct Deviation {
    /// `max|ours − ref| / max|ref|`.
    max_rel: f64,
    /// Largest `|ours − ref| / (atol·max|ref| + rtol·|ref|)` over the elements.
    worst: f64,
    /// Elements outside their bound, of `len`.
    outside: usize,
    len: usize,
    tol: Tolerance,
}

impl Deviation {
    fn within(&self) -> bool {
        self.max_rel <= self.tol.max_rel && self.worst <= 1.0
    }
}

impl fmt::Display for Deviation {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "max|Δ|/max|ref| {:.2e} (bound {:.0e}), worst element at {:.2} of atol {:.0e} + \
             rtol {:.0e} ({} of {} outside) → {}",
            self.max_rel,
            self.tol.max_rel,
            self.worst,
            self.tol.atol,
            self.tol.rtol,
            self.outside,
            self.len,
            if self.within() { "accept" } else { "reject" }
        )
    }
}

/// The one comparison of candle's output with a reference tensor (same shape), in f64.
fn compare(ours: &Tensor, reference: &Tensor, tol: Tolerance) -> Deviation {
    assert_eq!(ours.dims(), reference.dims(), "shape");
    let values = |t: &Tensor| {
        t.to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap()
    };
    let (ours, reference) = (values(ours), values(reference));
    let scale = reference.iter().fold(0f64, |m, r| m.max(r.abs()));
    let (mut max_diff, mut worst, mut outside) = (0f64, 0f64, 0);
    for (o, r) in ours.iter().zip(&reference) {
        let diff = (o - r).abs();
        let allowed = tol.atol * scale + tol.rtol * r.abs();
        let ratio = if diff == 0.0 { 0.0 } else { diff / allowed };
        max_diff = max_diff.max(diff);
        worst = worst.max(ratio);
        outside += usize::from(ratio > 1.0);
    }
    let max_rel = if max_diff == 0.0 {
        0.0
    } else {
        max_diff / scale
    };
    Deviation {
        max_rel,
        worst,
        outside,
        len: reference.len(),
        tol,
    }
}

/// Prints and asserts [`compare`].
fn assert_parity(what: &str, ours: &Tensor, reference: &Tensor, tol: Tolerance) {
    let d = compare(ours, reference, tol);
    eprintln!("{what}: {d}");
    assert!(d.within(), "{what}: {d}");
}

#[test]
fn fixture_was_made_with_the_pinned_reference_versions() {
    let meta = Reference::load().meta;
    let pins = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/requirements.txt"),
    )
    .unwrap();
    let pins: BTreeMap<&str, &str> = pins.lines().filter_map(|l| l.split_once("==")).collect();
    eprintln!("reference: {:?}", meta.versions);
    for package in ["pillow", "transformers", "torch"] {
        let recorded = meta.versions.get(package).map(String::as_str);
        // A local tag (`2.9.1+cpu`) names the build, not the version.
        let recorded = recorded.map(|v| v.split('+').next().unwrap());
        assert_eq!(recorded, pins.get(package).copied(), "{package}");
    }
}

#[test]
fn resizing_matches_pillow_on_both_pass_orders() {
    let r = Reference::load();
    let s = Florence2Config::tiny().image_size();
    let image_cases = r.meta.cases.iter().map(|c| {
        let key = |k: &str| format!("{}.{k}", c.name);
        (
            (c.width, c.height, s, s),
            key("image_rgb8"),
            key("resized_rgb8"),
        )
    });
    let small_cases = r.meta.resize_cases.iter().enumerate().map(|(i, c)| {
        let key = |k: &str| format!("resize.{i}.{k}");
        (
            (c.width, c.height, c.out_width, c.out_height),
            key("input"),
            key("output"),
        )
    });
    let mut checked = 0;
    for ((w, h, out_w, out_h), input, output) in image_cases.chain(small_cases) {
        assert_eq!(r.get(&input).dims(), &[h, w, 3], "{input}");
        let ours = resize_bicubic_rgb8(&r.bytes(&input), w as u32, h as u32, out_w, out_h).unwrap();
        let ours = Tensor::from_vec(ours, (out_h, out_w, 3), &Device::Cpu).unwrap();
        let what = format!("resize {w}×{h} → {out_w}×{out_h}");
        assert_parity(&what, &ours, r.get(&output), EXACT);
        checked += 1;
    }
    assert_eq!(checked, r.meta.cases.len() + r.meta.resize_cases.len());
}

#[test]
fn preprocessing_matches_the_florence2_processor() {
    let r = Reference::load();
    let s = Florence2Config::tiny().image_size();
    for case in &r.meta.cases {
        let key = format!("{}.image_rgb8", case.name);
        assert_eq!(r.get(&key).dims(), &[case.height, case.width, 3]);
        let rgb = r.bytes(&key);
        let ours = preprocess_image(&rgb, case.width as u32, case.height as u32, s, &Device::Cpu)
            .unwrap()
            .unsqueeze(0)
            .unwrap();
        let what = format!("{} {}×{} pixels", case.name, case.width, case.height);
        assert_parity(&what, &ours, &r.pixels(&case.name), EXACT);
    }
}

#[test]
fn tiny_model_matches_the_reference_at_every_stage_on_every_image_shape() {
    let r = Reference::load();
    let enc = r.encoder();
    let cfg = enc.config();
    let ids = r.ids("input_ids");
    assert_eq!(r.meta.input_ids, ids.to_vec2::<u32>().unwrap()[0]);
    let text = enc.embed_text(&ids).unwrap();
    assert_parity("text embeddings", &text, r.get("text_embeds"), EXACT);
    for case in &r.meta.cases {
        let outputs = stage_outputs(&enc, &r.pixels(&case.name), &ids, None);
        let tokens = cfg.num_image_tokens() + r.meta.input_ids.len();
        assert_eq!(
            outputs["encoder_output"].dims(),
            &[1, tokens, cfg.hidden_size()]
        );
        for (stage, ours) in &outputs {
            let what = format!("{} {stage}", case.name);
            assert_parity(
                &what,
                ours,
                r.get(&format!("{}.{stage}", case.name)),
                FORWARD,
            );
        }
    }
}

#[test]
fn batch_of_two_images_with_padded_instructions_matches_the_reference() {
    let r = Reference::load();
    let enc = r.encoder();
    let pixels: Vec<Tensor> = r.meta.batch.iter().map(|c| r.pixels(c)).collect();
    let pixels = Tensor::cat(&pixels, 0).unwrap();
    let ids = r.ids("batch.input_ids");
    let mask = r.get("batch.text_mask");
    let outputs = stage_outputs(&enc, &pixels, &ids, Some(mask));
    for (stage, ours) in &outputs {
        let what = format!("batch {stage}");
        assert_parity(&what, ours, r.get(&format!("batch.{stage}")), FORWARD);
    }

    // Row 1 holds the short instruction, padded to row 0's length and masked.
    let short = &r.meta.short_input_ids;
    let row1 = ids.get(1).unwrap().to_vec1::<u32>().unwrap();
    assert_eq!(&row1[..short.len()], short.as_slice());
    let mask1 = mask.get(1).unwrap().to_vec1::<i64>().unwrap();
    assert_eq!(mask1.iter().sum::<i64>() as usize, short.len());
    assert!(short.len() < r.meta.input_ids.len());

    // The full-length row needs no mask, and the padded row's real tokens do not see the
    // padding: each equals the unpadded encoding of its own image and instruction.
    let out = &outputs["encoder_output"];
    let n_image = enc.config().num_image_tokens();
    for (row, len) in [(0, r.meta.input_ids.len()), (1, short.len())] {
        let alone = stage_outputs(
            &enc,
            &pixels.narrow(0, row, 1).unwrap(),
            &ids.narrow(0, row, 1).unwrap().narrow(1, 0, len).unwrap(),
            None,
        );
        let kept = out
            .narrow(0, row, 1)
            .unwrap()
            .narrow(1, 0, n_image + len)
            .unwrap();
        let what = format!("batch row {row} vs unpadded");
        assert_parity(&what, &kept, &alone["encoder_output"], FORWARD);
    }
}

#[test]
fn the_comparison_rejects_slightly_wrong_models() {
    let r = Reference::load();
    let enc = r.encoder();
    let case = &r.meta.mutants.case;
    let outputs = stage_outputs(&enc, &r.pixels(case), &r.ids("input_ids"), None);
    for (stage, ours) in &outputs {
        let truth = compare(ours, r.get(&format!("{case}.{stage}")), FORWARD);
        assert!(truth.within(), "{case} {stage}: {truth}");
        for mutant in ["ln_eps", "nudge"] {
            let wrong = compare(ours, r.get(&format!("mutant.{mutant}.{stage}")), FORWARD);
            eprintln!("mutant {mutant} {stage}: {wrong}");
            assert!(!wrong.within(), "mutant {mutant} {stage} passes: {wrong}");
        }
    }
}

#[test]
fn gradients_match_the_reference_backward_pass() {
    let dev = Device::Cpu;
    let r = Reference::load();
    let cfg = Florence2Config::tiny();
    let (enc, varmap) =
        load_encoder_trainable(fixture("florence2_tiny.safetensors"), &cfg, &dev).unwrap();
    let out = enc
        .encode(
            &enc.encode_image(&r.pixels(&r.meta.grad_case)).unwrap(),
            &enc.embed_text(&r.ids("input_ids")).unwrap(),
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
    assert!(!r.meta.grad_names.is_empty());
    for name in &r.meta.grad_names {
        let got = grads
            .get(vars[name.as_str()].as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        assert_parity(
            &format!("grad {name}"),
            got,
            r.get(&format!("grad.{name}")),
            GRADIENT,
        );
    }
}

#[test]
fn tokenizer_json_gives_the_reference_ids() {
    let meta = Reference::load().meta;
    let tok = load_tokenizer(fixture("florence2_tokenizer.json")).unwrap();
    for (text, want) in [
        (&meta.instruction, &meta.input_ids),
        (&meta.short_instruction, &meta.short_input_ids),
    ] {
        let enc = tok.encode(text.as_str(), true).unwrap();
        assert_eq!(enc.get_ids(), want.as_slice(), "{text}");
        let ids = tokenize(&tok, text, &Device::Cpu).unwrap();
        assert_eq!(ids.to_vec2::<u32>().unwrap(), vec![want.clone()]);
    }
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
    let want = format!("{:?}", removed.dims());
    assert!(err.to_string().contains(&want), "{err}");

    let err = load_encoder(dir.path().join("absent.safetensors"), &cfg, &dev).unwrap_err();
    assert!(matches!(err, Florence2LoadError::Read { .. }), "{err}");
}
