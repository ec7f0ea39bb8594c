//! `geomvla eval semantic`: what a semantic-stage checkpoint's patch tokens say on held-out
//! episodes — the classifier's cross-entropy against the body-id images and how many of the
//! cells showing a task object it names as that object (object recall; always guessing the
//! commonest class, the table or the background, scores 0), and, for a head with the geometry
//! regressor, its mean errors in the objects' image heading (degrees, modulo a quarter turn)
//! and in the offset to their centres (cells), weighted by how much of a cell the object
//! covers, beside what always answering heading 0 and offset 0 scores.

use anyhow::{Context, Result, bail};
use candle_core::Device;
use geomvla_model::checkpoint::{self, WEIGHTS_FILE};
use geomvla_model::semantic::SemanticHead;
use geomvla_model::semantic::geometry::{GEOMETRY_TARGETS, GeometryErrors};
use serde_json::{Value, json};

use crate::commands::eval::{EvalDataArgs, held_out_samples};

/// Runs `geomvla eval semantic`; returns its JSON.
pub fn eval_semantic(a: &EvalDataArgs) -> Result<Value> {
    let Some(dir) = &a.policy else {
        bail!("give --policy: a checkpoint of `geomvla train --stage semantic`");
    };
    let device = Device::Cpu;
    let ckpt = checkpoint::load(dir, &device)?;
    let w = dir.join(WEIGHTS_FILE);
    let tensors = candle_core::safetensors::load(&w, &device)
        .with_context(|| format!("{}: cannot read the weights", w.display()))?;
    let head = SemanticHead::from_checkpoint(&tensors, ckpt.config.florence2.hidden_size())
        .with_context(|| format!("{}: the semantic classifier", w.display()))?
        .with_context(|| {
            format!(
                "{}: no semantic classifier (`semantic.*`): not a checkpoint of the semantic \
                 stage",
                w.display()
            )
        })?;
    let samples = held_out_samples(&ckpt.config, a)?;
    let (mut loss, mut hits, mut cells, mut n) = (0.0, 0usize, 0usize, 0usize);
    let views = ckpt.config.views.clone();
    // Per view: the regressor's errors, and what always answering heading 0 and "the centre
    // is here" scores.
    let mut geometry = vec![(GeometryErrors::default(), GeometryErrors::default()); views.len()];
    for (k, s) in samples.iter().enumerate() {
        let at = || format!("{} frame {}", s.origin.episode, s.origin.frame);
        let labels = s
            .patch_labels
            .as_ref()
            .with_context(|| format!("{}: no body-id images to score against", at()))?;
        let l = ckpt
            .model
            .semantic_loss(&s.observation, labels, &head)
            .with_context(at)?;
        loss += l.classes.to_scalar::<f32>()? as f64;
        for (v, e) in l.geometry_errors.iter().enumerate() {
            geometry[v].0.add(e);
        }
        for (v, t) in labels.geometry_tensors(&device)? {
            let zero = t.narrow(1, 0, GEOMETRY_TARGETS)?.zeros_like()?;
            geometry[v].1.add(&GeometryErrors::measure(&zero, &t)?);
        }
        hits += l.object_hits.0;
        cells += l.object_hits.1;
        n += 1;
        eprint!("\rsample {}/{}", k + 1, samples.len());
    }
    eprintln!();
    let errors = |e: &GeometryErrors| {
        json!({
            "heading_error_deg": e.mean_heading_deg(),
            "centre_offset_error_cells": e.mean_offset_cells(),
        })
    };
    let per_view: serde_json::Map<String, Value> = views
        .iter()
        .zip(&geometry)
        .map(|(name, (e, zero))| {
            (
                name.clone(),
                json!({ "regressor": errors(e), "answering_zero": errors(zero) }),
            )
        })
        .collect();
    Ok(json!({
        "policy": dir.display().to_string(),
        "samples": n,
        "cross_entropy": loss / n.max(1) as f64,
        "object_cells": cells,
        "object_recall": (cells > 0).then(|| hits as f64 / cells as f64),
        "geometry": per_view,
    }))
}
