//! A trainer's checkpoint: `training.json`, the AdamW moments beside the weights, and
//! [`Trainer::save`] / [`Trainer::resume`], which continue a run exactly.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use super::Trainer;
use crate::checkpoint::{self, CONFIG_FILE, CheckpointConfig, WEIGHTS_FILE};
use crate::train::error::{TrainError, file_err};
use crate::train::options::TrainOptions;

/// AdamW moments of a training checkpoint.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// Options, progress and provenance of a training checkpoint.
pub const TRAINING_FILE: &str = "training.json";

/// `training.json`: what a training checkpoint was made with and how far it got.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingRecord {
    /// Options of the run.
    pub options: TrainOptions,
    /// Optimiser steps done.
    pub step: usize,
    /// Samples in the training split.
    pub train_samples: usize,
    /// Whether Florence-2 held pretrained weights when the run started.
    pub pretrained_vlm: bool,
    /// Free-form provenance written by the caller: command line, data, seeds, commit.
    pub provenance: BTreeMap<String, String>,
}

impl Trainer {
    /// Writes a training checkpoint into `dir`: the weights and `config.json` (loadable by
    /// `checkpoint::load`, `trained: true`), the AdamW moments and `training.json`. Every file
    /// is written beside its final name and renamed into place, `config.json` last.
    pub fn save(
        &self,
        dir: &Path,
        train_samples: usize,
        provenance: &BTreeMap<String, String>,
    ) -> Result<TrainingRecord, TrainError> {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let record = TrainingRecord {
            options: self.options.clone(),
            step: self.step,
            train_samples,
            pretrained_vlm: self.pretrained_vlm,
            provenance: provenance.clone(),
        };
        let tmp = |name: &str| dir.join(format!(".{name}.partial"));
        let w = tmp(WEIGHTS_FILE);
        candle_core::safetensors::save(&self.tensors(), &w).map_err(|e| file_err(&w, e))?;
        let o = tmp(OPTIMIZER_FILE);
        self.optimizer.save(&o).map_err(|e| file_err(&o, e))?;
        let r = tmp(TRAINING_FILE);
        let json = serde_json::to_string_pretty(&record).map_err(|e| file_err(&r, e))?;
        std::fs::write(&r, json).map_err(|e| file_err(&r, e))?;
        let c = tmp(CONFIG_FILE);
        let json = serde_json::to_string_pretty(&CheckpointConfig {
            trained: true,
            pretrained_vlm: self.pretrained_vlm,
            provenance: provenance.clone(),
            model: self.cfg.clone(),
        })
        .map_err(|e| file_err(&c, e))?;
        std::fs::write(&c, json).map_err(|e| file_err(&c, e))?;
        for name in [WEIGHTS_FILE, OPTIMIZER_FILE, TRAINING_FILE, CONFIG_FILE] {
            let dst = dir.join(name);
            std::fs::rename(tmp(name), &dst).map_err(|e| file_err(&dst, e))?;
        }
        Ok(record)
    }

    /// Reopens a training checkpoint written by [`Trainer::save`] to continue the same run.
    pub fn resume(dir: &Path, device: &Device) -> Result<(Self, TrainingRecord), TrainError> {
        let rec_path = dir.join(TRAINING_FILE);
        let text = std::fs::read_to_string(&rec_path).map_err(|e| file_err(&rec_path, e))?;
        let record: TrainingRecord = serde_json::from_str(&text)
            .map_err(|e| file_err(&rec_path, format!("not a training record: {e}")))?;
        let cfg = checkpoint::read_config(dir)?.model;
        let w_path = dir.join(WEIGHTS_FILE);
        let weights = candle_core::safetensors::load(&w_path, device)
            .map_err(|e| file_err(&w_path, format!("cannot read safetensors: {e}")))?;
        let mut trainer = Self::new(
            cfg,
            &weights,
            record.options.clone(),
            record.pretrained_vlm,
            device,
        )
        .map_err(|e| file_err(&w_path, e))?;
        let o_path = dir.join(OPTIMIZER_FILE);
        let moments = candle_core::safetensors::load(&o_path, device)
            .map_err(|e| file_err(&o_path, format!("cannot read safetensors: {e}")))?;
        trainer
            .optimizer
            .load_state(&moments, record.step as u64)
            .map_err(|e| file_err(&o_path, e))?;
        trainer.step = record.step;
        Ok((trainer, record))
    }
}
