//! GeomVLA checkpoints: a directory with `config.json` (the [`GeomVlaConfig`] plus a
//! `trained` flag) beside `model.safetensors`, and optionally the Hugging Face
//! `tokenizer.json`.
//!
//! Tensor names are the model's `VarBuilder` paths (`florence2.vision_tower…`,
//! `trajectory.…`, `motion.…`, `action.…`, `joint.…`).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::init::NormalOrUniform;
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::GeomVlaConfig;
use crate::florence2::{encoder_tensor_names, load_tokenizer};
use crate::policy::{GeomVla, PolicyError, TextTokenizer};

/// The configuration file of a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";
/// The weights file of a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// The optional tokenizer of a checkpoint directory.
pub const TOKENIZER_FILE: &str = "tokenizer.json";

/// `config.json`: the model configuration and whether the weights were trained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    /// `false` for randomly initialised weights (commands should say so).
    pub trained: bool,
    /// Whether the Florence-2 encoder holds pretrained `microsoft/Florence-2-*` weights
    /// (training freezes it in stage one, as the paper does) rather than random ones.
    #[serde(default)]
    pub pretrained_vlm: bool,
    /// How the weights were made (for trained checkpoints: the commands, data and seeds).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub provenance: BTreeMap<String, String>,
    /// The model configuration.
    #[serde(flatten)]
    pub model: GeomVlaConfig,
}

/// Checkpoint errors; every one names the file.
#[derive(Debug, Error)]
pub enum CheckpointError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// `config.json` is not a valid configuration.
    #[error("{}: {message}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The weights do not fit the configuration (missing, mis-shaped or unexpected tensors).
    #[error("{}: {message}", path.display())]
    Weights {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the tensor.
        message: String,
    },
    /// Building the model failed.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// A loaded checkpoint.
#[derive(Debug)]
pub struct Checkpoint {
    /// The policy, with the checkpoint's tokenizer if it has one.
    pub model: GeomVla,
    /// Its configuration.
    pub config: GeomVlaConfig,
    /// Whether the weights were trained.
    pub trained: bool,
    /// Whether Florence-2 holds pretrained weights.
    pub pretrained_vlm: bool,
    /// The directory it was read from.
    pub dir: PathBuf,
}

/// FNV-1a of a tensor name, mixed with the seed: every tensor gets its own random stream, so
/// initial values do not depend on the order in which modules are built.
fn tensor_seed(seed: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Creates every requested tensor from `ChaCha8Rng(seed, name)` following its `Init` hint.
struct SeededInit {
    seed: u64,
    tensors: Arc<Mutex<HashMap<String, Tensor>>>,
}

impl SimpleBackend for SeededInit {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut store = self.tensors.lock().expect("init lock");
        if let Some(t) = store.get(name) {
            if t.shape() != &s {
                candle_core::bail!("tensor {name} requested as {s:?} and {:?}", t.shape());
            }
            return Ok(t.clone());
        }
        let n = s.elem_count();
        let mut rng = ChaCha8Rng::seed_from_u64(tensor_seed(self.seed, name));
        let normal = |rng: &mut ChaCha8Rng, mean: f64, std: f64| -> Vec<f32> {
            (0..n)
                .map(|_| (mean + std * rng.sample::<f64, _>(StandardNormal)) as f32)
                .collect()
        };
        let uniform = |rng: &mut ChaCha8Rng, lo: f64, up: f64| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..up) as f32).collect()
        };
        let values = match h {
            Init::Const(c) => vec![c as f32; n],
            Init::Randn { mean, stdev } => normal(&mut rng, mean, stdev),
            Init::Uniform { lo, up } => uniform(&mut rng, lo, up),
            Init::Kaiming {
                dist,
                fan,
                non_linearity,
            } => {
                let std = non_linearity.gain() / (fan.for_shape(&s) as f64).sqrt();
                match dist {
                    NormalOrUniform::Normal => normal(&mut rng, 0.0, std),
                    NormalOrUniform::Uniform => {
                        let b = 3f64.sqrt() * std;
                        uniform(&mut rng, -b, b)
                    }
                }
            }
        };
        let t = Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?;
        store.insert(name.to_string(), t.clone());
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        self.tensors
            .lock()
            .expect("init lock")
            .get(name)
            .cloned()
            .ok_or_else(|| candle_core::Error::Msg(format!("no tensor {name}")))
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.lock().expect("init lock").contains_key(name)
    }
}

/// Serves tensors of a loaded file and records which names the model read.
struct Recorded {
    tensors: HashMap<String, Tensor>,
    read: Arc<Mutex<BTreeSet<String>>>,
}

impl SimpleBackend for Recorded {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.read
            .lock()
            .expect("read lock")
            .insert(name.to_string());
        SimpleBackend::get(&self.tensors, s, name, h, dtype, dev)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        self.read
            .lock()
            .expect("read lock")
            .insert(name.to_string());
        SimpleBackend::get_unchecked(&self.tensors, name, dtype, dev)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}

/// A policy with deterministic random weights (`seed`), and those weights by name.
pub fn random_weights(
    cfg: &GeomVlaConfig,
    seed: u64,
    device: &Device,
) -> Result<(GeomVla, HashMap<String, Tensor>), PolicyError> {
    let tensors = Arc::new(Mutex::new(HashMap::new()));
    let backend = SeededInit {
        seed,
        tensors: tensors.clone(),
    };
    let vb = VarBuilder::from_backend(Box::new(backend), DType::F32, device.clone());
    let model = GeomVla::new(cfg, vb)?;
    let map = tensors.lock().expect("init lock").clone();
    Ok((model, map))
}

/// `build` on a trainable `VarMap` whose variables start from the seeded initialisation of
/// [`random_weights`] (the same values for the same names and seed), for training a module
/// on its own deterministically.
pub fn seeded_trainable<T>(
    seed: u64,
    device: &Device,
    build: impl Fn(VarBuilder) -> candle_core::Result<T>,
) -> candle_core::Result<(T, VarMap)> {
    let tensors = Arc::new(Mutex::new(HashMap::new()));
    let backend = SeededInit {
        seed,
        tensors: tensors.clone(),
    };
    build(VarBuilder::from_backend(
        Box::new(backend),
        DType::F32,
        device.clone(),
    ))?;
    let varmap = VarMap::new();
    let module = build(VarBuilder::from_varmap(&varmap, DType::F32, device))?;
    let seeded = tensors.lock().expect("init lock");
    for (name, var) in varmap.data().lock().expect("varmap lock").iter() {
        let t = seeded
            .get(name)
            .ok_or_else(|| candle_core::Error::Msg(format!("no seeded tensor {name}")))?;
        var.set(t)?;
    }
    Ok((module, varmap))
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `config.json` and `model.safetensors` into `dir` (created if needed).
pub fn save(
    dir: &Path,
    cfg: &GeomVlaConfig,
    tensors: &HashMap<String, Tensor>,
    trained: bool,
) -> Result<(), CheckpointError> {
    write(
        dir,
        &CheckpointConfig {
            trained,
            pretrained_vlm: false,
            provenance: BTreeMap::new(),
            model: cfg.clone(),
        },
        tensors,
    )
}

/// Writes `config.json` (from `meta`) and `model.safetensors` into `dir`.
fn write(
    dir: &Path,
    meta: &CheckpointConfig,
    tensors: &HashMap<String, Tensor>,
) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let cfg_path = dir.join(CONFIG_FILE);
    let json = serde_json::to_string_pretty(meta).map_err(|e| CheckpointError::Config {
        path: cfg_path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&cfg_path, json).map_err(io(&cfg_path))?;
    let w_path = dir.join(WEIGHTS_FILE);
    candle_core::safetensors::save(tensors, &w_path).map_err(|e| CheckpointError::Weights {
        path: w_path.clone(),
        message: e.to_string(),
    })
}

/// [`save`] for the variables of a training `VarMap`.
pub fn save_varmap(
    dir: &Path,
    cfg: &GeomVlaConfig,
    vars: &VarMap,
    trained: bool,
) -> Result<(), CheckpointError> {
    let tensors: HashMap<String, Tensor> = vars
        .data()
        .lock()
        .expect("varmap lock")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    save(dir, cfg, &tensors, trained)
}

/// Writes a checkpoint of preset `preset` with deterministic random weights (`trained:
/// false`) into `dir`; returns its configuration.
pub fn init_random(preset: &str, seed: u64, dir: &Path) -> Result<GeomVlaConfig, CheckpointError> {
    let cfg = GeomVlaConfig::preset(preset).map_err(PolicyError::from)?;
    init_random_config(&cfg, seed, dir)?;
    Ok(cfg)
}

/// [`init_random`] for an explicit configuration.
pub fn init_random_config(
    cfg: &GeomVlaConfig,
    seed: u64,
    dir: &Path,
) -> Result<(), CheckpointError> {
    let (_, tensors) = random_weights(cfg, seed, &Device::Cpu)?;
    save(dir, cfg, &tensors, false)
}

/// Writes an untrained GeomVLA checkpoint (`trained: false`) of `cfg` into `dir` whose
/// Florence-2 encoder comes from a Hugging Face `microsoft/Florence-2-*` `model.safetensors`
/// (any float dtype; decoder and LM head ignored) and whose other modules are seeded random.
/// The Florence-2 `tokenizer.json`, if given, is copied beside it.
pub fn init_with_florence2(
    cfg: &GeomVlaConfig,
    seed: u64,
    florence2_weights: &Path,
    tokenizer: Option<&Path>,
    dir: &Path,
) -> Result<(), CheckpointError> {
    let (_, mut tensors) = random_weights(cfg, seed, &Device::Cpu)?;
    let err = |message: String| CheckpointError::Weights {
        path: florence2_weights.to_path_buf(),
        message,
    };
    // SAFETY: read-only mapping, dropped before returning; the file is not modified meanwhile.
    let st = unsafe { candle_core::safetensors::MmapedSafetensors::new(florence2_weights) }
        .map_err(|e| err(format!("cannot read safetensors: {e}")))?;
    const SHARED: &str = "language_model.model.shared.weight";
    const SHARED_ALIAS: &str = "language_model.model.encoder.embed_tokens.weight";
    for (name, expected) in encoder_tensor_names(&cfg.florence2) {
        let stored = if name == SHARED && st.get(SHARED).is_err() {
            SHARED_ALIAS
        } else {
            name.as_str()
        };
        let t = st.load(stored, &Device::Cpu).map_err(|_| {
            err(format!(
                "missing Florence-2 tensor {name} (expected shape {expected:?})"
            ))
        })?;
        if t.dims() != expected.as_slice() {
            return Err(err(format!(
                "Florence-2 tensor {name} has shape {:?}, the `{}` preset expects {expected:?}",
                t.dims(),
                cfg.preset
            )));
        }
        let t = t
            .to_dtype(DType::F32)
            .map_err(|e| err(format!("tensor {name}: {e}")))?;
        tensors.insert(format!("florence2.{name}"), t);
    }
    write(
        dir,
        &CheckpointConfig {
            trained: false,
            pretrained_vlm: true,
            provenance: BTreeMap::new(),
            model: cfg.clone(),
        },
        &tensors,
    )?;
    if let Some(tok) = tokenizer {
        let dst = dir.join(TOKENIZER_FILE);
        std::fs::copy(tok, &dst).map_err(io(tok))?;
    }
    Ok(())
}

/// Reads `config.json` of a checkpoint directory.
pub fn read_config(dir: &Path) -> Result<CheckpointConfig, CheckpointError> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let cfg: CheckpointConfig =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Config {
            path: path.clone(),
            message: format!("not a GeomVLA configuration: {e}"),
        })?;
    cfg.model.validate().map_err(|e| CheckpointError::Config {
        path: path.clone(),
        message: e.to_string(),
    })?;
    Ok(cfg)
}

/// Loads a checkpoint directory onto `device`. A tensor that is missing, has the wrong shape
/// or is not used by the configuration is an error naming it.
pub fn load(dir: &Path, device: &Device) -> Result<Checkpoint, CheckpointError> {
    let cfg = read_config(dir)?;
    let w_path = dir.join(WEIGHTS_FILE);
    if !w_path.exists() {
        return Err(CheckpointError::Io {
            path: w_path,
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "weights file not found"),
        });
    }
    let tensors =
        candle_core::safetensors::load(&w_path, device).map_err(|e| CheckpointError::Weights {
            path: w_path.clone(),
            message: format!("cannot read safetensors: {e}"),
        })?;
    let tok_path = dir.join(TOKENIZER_FILE);
    let tokenizer = if tok_path.exists() {
        let tok = load_tokenizer(&tok_path).map_err(|e| CheckpointError::Config {
            path: tok_path.clone(),
            message: e.to_string(),
        })?;
        Some(TextTokenizer::HuggingFace(Box::new(tok)))
    } else {
        None
    };
    assemble(dir, cfg, tensors, tokenizer, device)
}

/// Loads a checkpoint held in memory (`config.json` text and `model.safetensors` bytes, e.g.
/// one embedded in the binary); `label` stands for its directory in messages.
pub fn load_from_memory(
    label: &Path,
    config_json: &str,
    weights: &[u8],
    device: &Device,
) -> Result<Checkpoint, CheckpointError> {
    let path = label.join(CONFIG_FILE);
    let cfg: CheckpointConfig =
        serde_json::from_str(config_json).map_err(|e| CheckpointError::Config {
            path: path.clone(),
            message: format!("not a GeomVLA configuration: {e}"),
        })?;
    cfg.model.validate().map_err(|e| CheckpointError::Config {
        path,
        message: e.to_string(),
    })?;
    let tensors = candle_core::safetensors::load_buffer(weights, device).map_err(|e| {
        CheckpointError::Weights {
            path: label.join(WEIGHTS_FILE),
            message: format!("cannot read safetensors: {e}"),
        }
    })?;
    assemble(label, cfg, tensors, None, device)
}

/// Builds the policy of `cfg` from `tensors`, checking that every tensor is used.
fn assemble(
    dir: &Path,
    cfg: CheckpointConfig,
    tensors: HashMap<String, Tensor>,
    tokenizer: Option<TextTokenizer>,
    device: &Device,
) -> Result<Checkpoint, CheckpointError> {
    let w_path = dir.join(WEIGHTS_FILE);
    let weights_err = |message: String| CheckpointError::Weights {
        path: w_path.clone(),
        message,
    };
    let names: BTreeSet<String> = tensors.keys().cloned().collect();
    let read = Arc::new(Mutex::new(BTreeSet::new()));
    let vb = VarBuilder::from_backend(
        Box::new(Recorded {
            tensors,
            read: read.clone(),
        }),
        DType::F32,
        device.clone(),
    );
    let preset = &cfg.model.preset;
    let model = GeomVla::new(&cfg.model, vb).map_err(|e| {
        weights_err(format!(
            "weights do not fit the `{preset}` configuration in {CONFIG_FILE}: {e}"
        ))
    })?;
    let read = read.lock().expect("read lock");
    // The semantic stage's classifier is saved with its checkpoint; the policy never reads it.
    let unused: Vec<&String> = names
        .difference(&read)
        .filter(|n| !n.starts_with("semantic."))
        .collect();
    if let Some(first) = unused.first() {
        return Err(weights_err(format!(
            "{} tensor(s) are not part of the `{preset}` configuration in {CONFIG_FILE}, e.g. {first}",
            unused.len()
        )));
    }
    let model = match tokenizer {
        Some(t) => model.with_tokenizer(t),
        None => model,
    };
    Ok(Checkpoint {
        model,
        config: cfg.model,
        trained: cfg.trained,
        pretrained_vlm: cfg.pretrained_vlm,
        dir: dir.to_path_buf(),
    })
}
