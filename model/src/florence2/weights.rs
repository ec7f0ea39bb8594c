//! Loading the encoder half of a `microsoft/Florence-2-*` `model.safetensors` (the original
//! `trust_remote_code` tensor names) and its `tokenizer.json`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use super::{Florence2Config, Florence2Encoder};

/// Why a Florence-2 checkpoint or tokenizer could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum Florence2LoadError {
    /// The configuration itself is inconsistent.
    #[error("invalid Florence-2 config: {0}")]
    Config(String),
    /// The file is missing or not a safetensors file.
    #[error("{}: cannot read safetensors: {source}", file.display())]
    Read {
        /// The checkpoint path.
        file: PathBuf,
        /// The underlying error.
        source: Box<candle_core::Error>,
    },
    /// A tensor the encoder needs is absent.
    #[error("{}: missing tensor `{name}` (expected shape {expected:?})", file.display())]
    Missing {
        /// The checkpoint path.
        file: PathBuf,
        /// The tensor name.
        name: String,
        /// The shape the configuration implies.
        expected: Vec<usize>,
    },
    /// A tensor has a shape other than the configuration implies.
    #[error("{}: tensor `{name}` has shape {found:?}, expected {expected:?} for this config", file.display())]
    Shape {
        /// The checkpoint path.
        file: PathBuf,
        /// The tensor name.
        name: String,
        /// The shape in the file.
        found: Vec<usize>,
        /// The shape the configuration implies.
        expected: Vec<usize>,
    },
    /// A tensor could not be converted to a candle tensor (e.g. an unsupported dtype).
    #[error("{}: tensor `{name}`: {source}", file.display())]
    Tensor {
        /// The checkpoint path.
        file: PathBuf,
        /// The tensor name.
        name: String,
        /// The underlying error.
        source: Box<candle_core::Error>,
    },
    /// The tensors were read but the model could not be built from them.
    #[error("{}: building the encoder: {source}", file.display())]
    Build {
        /// The checkpoint path.
        file: PathBuf,
        /// The underlying error.
        source: Box<candle_core::Error>,
    },
    /// `tokenizer.json` could not be read or parsed.
    #[error("{}: cannot load tokenizer: {message}", file.display())]
    Tokenizer {
        /// The tokenizer path.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// The token table, which checkpoints may store under either of these names (they are tied).
const SHARED: &str = "language_model.model.shared.weight";
const SHARED_ALIAS: &str = "language_model.model.encoder.embed_tokens.weight";

/// Every tensor the encoder reads, with its shape, under the original checkpoint names.
pub fn encoder_tensor_names(cfg: &Florence2Config) -> Vec<(String, Vec<usize>)> {
    let v = &cfg.vision;
    let mut out: Vec<(String, Vec<usize>)> = Vec::new();
    let mut push = |name: String, shape: &[usize]| out.push((name, shape.to_vec()));
    for i in 0..v.dim_embed.len() {
        let c_in = if i == 0 {
            v.in_chans
        } else {
            v.dim_embed[i - 1]
        };
        let c = v.dim_embed[i];
        let k = v.patch_size[i];
        let p = format!("vision_tower.convs.{i}");
        push(format!("{p}.proj.weight"), &[c, c_in, k, k]);
        push(format!("{p}.proj.bias"), &[c]);
        let norm = if v.patch_prenorm[i] { c_in } else { c };
        push(format!("{p}.norm.weight"), &[norm]);
        push(format!("{p}.norm.bias"), &[norm]);
        let hidden = (c as f64 * v.mlp_ratio) as usize;
        for j in 0..v.depths[i] {
            for (block, attn) in [
                ("spatial_block", "window_attn"),
                ("channel_block", "channel_attn"),
            ] {
                let b = format!("vision_tower.blocks.{i}.{j}.{block}");
                for conv in ["conv1", "conv2"] {
                    push(format!("{b}.{conv}.fn.dw.weight"), &[c, 1, 3, 3]);
                    push(format!("{b}.{conv}.fn.dw.bias"), &[c]);
                }
                push(format!("{b}.{attn}.norm.weight"), &[c]);
                push(format!("{b}.{attn}.norm.bias"), &[c]);
                push(format!("{b}.{attn}.fn.qkv.weight"), &[3 * c, c]);
                push(format!("{b}.{attn}.fn.qkv.bias"), &[3 * c]);
                push(format!("{b}.{attn}.fn.proj.weight"), &[c, c]);
                push(format!("{b}.{attn}.fn.proj.bias"), &[c]);
                push(format!("{b}.ffn.norm.weight"), &[c]);
                push(format!("{b}.ffn.norm.bias"), &[c]);
                push(format!("{b}.ffn.fn.net.fc1.weight"), &[hidden, c]);
                push(format!("{b}.ffn.fn.net.fc1.bias"), &[hidden]);
                push(format!("{b}.ffn.fn.net.fc2.weight"), &[c, hidden]);
                push(format!("{b}.ffn.fn.net.fc2.bias"), &[c]);
            }
        }
    }
    let c = *v.dim_embed.last().expect("DaViT has stages");
    let d = v.projection_dim;
    push(
        "image_pos_embed.row_embeddings.weight".into(),
        &[v.max_pos_embeddings, c / 2],
    );
    push(
        "image_pos_embed.column_embeddings.weight".into(),
        &[v.max_pos_embeddings, c - c / 2],
    );
    push("image_projection".into(), &[c, d]);
    push("image_proj_norm.weight".into(), &[d]);
    push("image_proj_norm.bias".into(), &[d]);
    let t = &cfg.text;
    let d = t.d_model;
    push(SHARED.into(), &[t.vocab_size, d]);
    let e = "language_model.model.encoder";
    push(
        format!("{e}.embed_positions.weight"),
        &[t.max_position_embeddings + 2, d],
    );
    push(format!("{e}.layernorm_embedding.weight"), &[d]);
    push(format!("{e}.layernorm_embedding.bias"), &[d]);
    for l in 0..t.encoder_layers {
        let p = format!("{e}.layers.{l}");
        for proj in ["q_proj", "k_proj", "v_proj", "out_proj"] {
            push(format!("{p}.self_attn.{proj}.weight"), &[d, d]);
            push(format!("{p}.self_attn.{proj}.bias"), &[d]);
        }
        push(format!("{p}.self_attn_layer_norm.weight"), &[d]);
        push(format!("{p}.self_attn_layer_norm.bias"), &[d]);
        push(format!("{p}.fc1.weight"), &[t.encoder_ffn_dim, d]);
        push(format!("{p}.fc1.bias"), &[t.encoder_ffn_dim]);
        push(format!("{p}.fc2.weight"), &[d, t.encoder_ffn_dim]);
        push(format!("{p}.fc2.bias"), &[d]);
        push(format!("{p}.final_layer_norm.weight"), &[d]);
        push(format!("{p}.final_layer_norm.bias"), &[d]);
    }
    out
}

/// Loads the encoder half of a Florence-2 `model.safetensors` (any float dtype, converted to
/// f32). The decoder and LM head in the file are ignored; a missing or mis-shaped tensor is an
/// error naming it and the file.
pub fn load_encoder(
    path: impl AsRef<Path>,
    cfg: &Florence2Config,
    device: &Device,
) -> Result<Florence2Encoder, Florence2LoadError> {
    let file = path.as_ref().to_path_buf();
    let tensors = read_encoder_tensors(&file, cfg, device)?;
    let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
    Florence2Encoder::new(cfg, vb).map_err(|e| Florence2LoadError::Build {
        file,
        source: Box::new(e),
    })
}

/// As [`load_encoder`], with every weight a trainable variable of the returned `VarMap` (for
/// fine-tuning; pass `varmap.all_vars()` to an optimiser).
pub fn load_encoder_trainable(
    path: impl AsRef<Path>,
    cfg: &Florence2Config,
    device: &Device,
) -> Result<(Florence2Encoder, VarMap), Florence2LoadError> {
    let file = path.as_ref().to_path_buf();
    let tensors = read_encoder_tensors(&file, cfg, device)?;
    let build = |e| Florence2LoadError::Build {
        file: file.clone(),
        source: Box::new(e),
    };
    let varmap = VarMap::new();
    {
        let mut data = varmap.data().lock().expect("fresh VarMap");
        for (name, t) in tensors {
            data.insert(name, Var::from_tensor(&t).map_err(build)?);
        }
    }
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let enc = Florence2Encoder::new(cfg, vb).map_err(build)?;
    Ok((enc, varmap))
}

/// Reads and checks every tensor of [`encoder_tensor_names`] from `file`, as f32.
fn read_encoder_tensors(
    file: &Path,
    cfg: &Florence2Config,
    device: &Device,
) -> Result<HashMap<String, Tensor>, Florence2LoadError> {
    let file = file.to_path_buf();
    cfg.validate().map_err(Florence2LoadError::Config)?;
    // SAFETY: the mapping is read-only and only lives for this function; the file is not
    // expected to be modified while it is being loaded.
    let st = unsafe { candle_core::safetensors::MmapedSafetensors::new(&file) }.map_err(|e| {
        Florence2LoadError::Read {
            file: file.clone(),
            source: Box::new(e),
        }
    })?;
    let mut tensors = HashMap::new();
    for (name, expected) in encoder_tensor_names(cfg) {
        let stored = if name == SHARED && st.get(SHARED).is_err() {
            SHARED_ALIAS
        } else {
            name.as_str()
        };
        let view = st.get(stored).map_err(|_| Florence2LoadError::Missing {
            file: file.clone(),
            name: name.clone(),
            expected: expected.clone(),
        })?;
        if view.shape() != expected.as_slice() {
            return Err(Florence2LoadError::Shape {
                file: file.clone(),
                name,
                found: view.shape().to_vec(),
                expected,
            });
        }
        let tensor = st
            .load(stored, device)
            .and_then(|t| t.to_dtype(DType::F32))
            .map_err(|e| Florence2LoadError::Tensor {
                file: file.clone(),
                name: name.clone(),
                source: Box::new(e),
            })?;
        tensors.insert(name, tensor);
    }
    Ok(tensors)
}

/// Seeded random weights for every tensor in [`encoder_tensor_names`] (LayerNorms start at
/// identity, everything else uniform in ±1/√fan_in), for tests, benchmarks and demos without a
/// downloaded checkpoint. Returns a builder to pass to [`Florence2Encoder::new`].
pub fn seeded_random_weights(
    cfg: &Florence2Config,
    seed: u64,
    device: &Device,
) -> candle_core::Result<VarBuilder<'static>> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut tensors = HashMap::new();
    for (name, shape) in encoder_tensor_names(cfg) {
        let n: usize = shape.iter().product();
        let is_norm = name.contains("norm");
        let values: Vec<f32> = if is_norm && name.ends_with(".weight") {
            vec![1.0; n]
        } else if is_norm && name.ends_with(".bias") {
            vec![0.0; n]
        } else {
            let fan_in = if shape.len() > 1 { n / shape[0] } else { n };
            let bound = if name.ends_with("embeddings.weight") || name == SHARED {
                1.0
            } else {
                1.0 / (fan_in.max(1) as f32).sqrt()
            };
            (0..n).map(|_| rng.random_range(-bound..bound)).collect()
        };
        tensors.insert(name, Tensor::from_vec(values, shape, device)?);
    }
    Ok(VarBuilder::from_tensors(tensors, DType::F32, device))
}

/// Loads a Hugging Face `tokenizer.json` (Florence-2 ships BART's byte-level BPE).
pub fn load_tokenizer(path: impl AsRef<Path>) -> Result<tokenizers::Tokenizer, Florence2LoadError> {
    let file = path.as_ref();
    tokenizers::Tokenizer::from_file(file).map_err(|e| Florence2LoadError::Tokenizer {
        file: file.to_path_buf(),
        message: e.to_string(),
    })
}

/// Tokenises one instruction as the Florence-2 processor does (`<s> … </s>`) → `(1, L)` u32 ids.
pub fn tokenize(
    tokenizer: &tokenizers::Tokenizer,
    text: &str,
    device: &Device,
) -> candle_core::Result<candle_core::Tensor> {
    let enc = tokenizer
        .encode(text, true)
        .map_err(|e| candle_core::Error::Msg(format!("tokenizing {text:?}: {e}")))?;
    candle_core::Tensor::new(enc.get_ids(), device)?.unsqueeze(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn name_list_is_exactly_what_the_model_reads() -> candle_core::Result<()> {
        let cfg = Florence2Config::tiny();
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        Florence2Encoder::new(&cfg, vb)?;
        let mut built: Vec<(String, Vec<usize>)> = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.dims().to_vec()))
            .collect();
        built.sort();
        let mut listed = encoder_tensor_names(&cfg);
        listed.sort();
        assert_eq!(built, listed);
        Ok(())
    }
}
