//! The training loop of both stages: deterministic batches, AdamW with warm-up and cosine
//! decay, global-norm clipping, gradient accumulation, checkpoints that resume exactly.
//!
//! Everything random is a function of `(seed, step, sample slot)`: which samples a step sees
//! (an epoch-wise permutation of the split) and each sample's flow noise and time. Together
//! with the saved AdamW moments this makes N steps, a stop and N resumed steps give the same
//! weights as 2N steps in one run.
//!
//! Samples go through the model one at a time (the policy's step path is batch-1), on
//! `workers` threads at once; a step sums the gradients of `batch_size × grad_accum` samples in
//! slot order, each loss scaled by their count, so batch and accumulation are the same
//! mathematics here and differ only in name, and the number of workers changes nothing but
//! the speed.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::optim::{AdamW, AdamWParams, clip_global_norm};
use super::sample::Sample;
use super::schedule::LrSchedule;
use crate::checkpoint::{self, CONFIG_FILE, CheckpointConfig, CheckpointError, WEIGHTS_FILE};
use crate::config::GeomVlaConfig;
use crate::observation::Observation;
use crate::policy::{GeomVla, PolicyError};

/// AdamW moments of a training checkpoint.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// Options, progress and provenance of a training checkpoint.
pub const TRAINING_FILE: &str = "training.json";
/// Per-step metrics, appended while training.
pub const METRICS_FILE: &str = "metrics.csv";

/// The paper's two training stages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Stage one: the 3D scene trajectory denoiser with the motion-weighted flow loss.
    #[serde(rename = "traj")]
    Trajectory,
    /// Stage two: action denoiser + trajectory denoiser + VLM with the action loss only.
    Policy,
}

impl Stage {
    /// `traj` or `policy`.
    pub fn name(&self) -> &'static str {
        match self {
            Stage::Trajectory => "traj",
            Stage::Policy => "policy",
        }
    }

    /// Whether variable `name` is trained in this stage under `options`.
    fn trains(&self, name: &str, options: &TrainOptions) -> bool {
        let frozen_vision_stages = options.frozen_vision_stages;
        if options.freeze_vlm && name.starts_with("florence2.") {
            return false;
        }
        if options.frozen_trajectory && name.starts_with("trajectory.") {
            return false;
        }
        let fixed_stage = ["convs", "blocks"].iter().any(|part| {
            name.strip_prefix(&format!("florence2.vision_tower.{part}."))
                .and_then(|rest| rest.split('.').next()?.parse::<usize>().ok())
                .is_some_and(|stage| stage < frozen_vision_stages)
        });
        if fixed_stage {
            return false;
        }
        match self {
            Stage::Trajectory => name.starts_with("trajectory.") || name.starts_with("florence2."),
            Stage::Policy => true,
        }
    }
}

/// Hyper-parameters of one training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Which stage.
    pub stage: Stage,
    /// Optimiser steps of the whole run.
    pub steps: usize,
    /// Samples per micro-batch.
    pub batch_size: usize,
    /// Micro-batches per optimiser step.
    pub grad_accum: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Linear warm-up steps.
    pub warmup: usize,
    /// Final learning rate of the cosine decay, as a fraction of `lr`.
    pub lr_floor: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Global gradient-norm bound (0: no clipping).
    pub clip_norm: f64,
    /// Seed of batch order, flow noise and flow times.
    pub seed: u64,
    /// Save a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Keep Florence-2 fixed (the paper does with its pretrained weights).
    pub freeze_vlm: bool,
    /// Standard deviation (metres, per axis) of Gaussian noise added to each stage-two
    /// sample's proprioceptive end-effector position, drawn afresh every step; the
    /// demonstrated chunk keeps its recorded poses, so the policy learns to steer back to
    /// them from a pose a little off the demonstration. 0 (the default): none.
    #[serde(default)]
    pub proprio_noise_m: f64,
    /// With the VLM trained, DaViT's first this many stages stay fixed and their output is
    /// computed once per image (`GeomVla::with_frozen_vision_stages`); the later stages,
    /// projector and encoder train. 0 (the default): all of Florence-2 trains.
    #[serde(default)]
    pub frozen_vision_stages: usize,
    /// Stage two only: keep the trajectory denoiser as stage one left it
    /// (`GeomVla::with_frozen_trajectory`; a deviation from the paper, which trains it on with
    /// the action loss), so its predictions keep stage one's accuracy and, with the VLM
    /// frozen, each sample's motion stage is computed once. The motion fusion and the action
    /// denoiser train. `false` (the default): the paper's stage two.
    #[serde(default)]
    pub frozen_trajectory: bool,
}

impl TrainOptions {
    /// Samples each optimiser step sees.
    pub fn samples_per_step(&self) -> usize {
        self.batch_size * self.grad_accum
    }

    /// The learning-rate schedule of the run.
    pub fn schedule(&self) -> LrSchedule {
        LrSchedule {
            peak: self.lr,
            warmup: self.warmup,
            total: self.steps,
            floor: self.lr_floor,
        }
    }

    fn validate(&self) -> Result<(), TrainError> {
        if self.steps == 0 || self.batch_size == 0 || self.grad_accum == 0 {
            return Err(TrainError::Options(
                "steps, batch size and gradient accumulation must be positive".into(),
            ));
        }
        if !(self.proprio_noise_m.is_finite() && self.proprio_noise_m >= 0.0) {
            return Err(TrainError::Options(format!(
                "proprioception noise {} m must be zero or positive",
                self.proprio_noise_m
            )));
        }
        if self.frozen_trajectory && self.stage == Stage::Trajectory {
            return Err(TrainError::Options(
                "a frozen trajectory denoiser is for stage two: stage one trains it".into(),
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(TrainError::Options(format!(
                "learning rate {} must be positive",
                self.lr
            )));
        }
        Ok(())
    }
}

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

/// Training errors; file errors name the file.
#[derive(Debug, Error)]
pub enum TrainError {
    /// Options out of range.
    #[error("training options: {0}")]
    Options(String),
    /// The data cannot train this stage (what and why).
    #[error("training data: {0}")]
    Data(String),
    /// A sample was refused by the model.
    #[error("sample {origin}: {source}")]
    Sample {
        /// `episode frame t`.
        origin: String,
        /// Why.
        source: PolicyError,
    },
    /// A checkpoint could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A file of a training checkpoint.
    #[error("{}: {message}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Building the model failed.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Where one optimiser step's time went, milliseconds. Forward and backward are summed over
/// the step's samples: with several workers they add up to more than the step's wall time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// Picking and copying the samples.
    pub data_ms: f64,
    /// Forward passes (losses), summed over the samples.
    pub forward_ms: f64,
    /// Backward passes, summed over the samples.
    pub backward_ms: f64,
    /// Clipping and the AdamW update.
    pub optimizer_ms: f64,
}

/// What one optimiser step did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepReport {
    /// 1-based index of the step just taken.
    pub step: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Mean loss over the step's samples.
    pub loss: f64,
    /// Mean flow-matching term (the whole loss in stage one).
    pub flow: f64,
    /// Mean gripper BCE (stage two; 0 in stage one).
    pub bce: f64,
    /// Mean joint-angle flow loss (stage two of GeomVLA-JA; 0 otherwise).
    pub joint: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Samples the step saw.
    pub samples: usize,
    /// Time split.
    pub times: StepTimes,
    /// `samples / wall time of the step`.
    pub samples_per_s: f64,
}

impl StepReport {
    /// The CSV header matching [`StepReport::csv_row`].
    pub const CSV_HEADER: &'static str = "step,lr,loss,flow,bce,joint,grad_norm,samples,samples_per_s,data_ms,forward_ms,backward_ms,optimizer_ms";

    /// One CSV row.
    pub fn csv_row(&self) -> String {
        let t = &self.times;
        format!(
            "{},{:.6e},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.4},{:.2},{:.2},{:.2},{:.2}",
            self.step,
            self.lr,
            self.loss,
            self.flow,
            self.bce,
            self.joint,
            self.grad_norm,
            self.samples,
            self.samples_per_s,
            t.data_ms,
            t.forward_ms,
            t.backward_ms,
            t.optimizer_ms
        )
    }
}

/// The sample indices of optimiser step `step` (0-based): slot `j` of the step is sample
/// `perm_e[g mod n]` with `g = step·per_step + j`, `e = g / n` and `perm_e` the permutation
/// of epoch `e` drawn from `ChaCha8Rng(seed, e)`.
pub fn batch_indices(seed: u64, step: usize, per_step: usize, n: usize) -> Vec<usize> {
    let mut out = Vec::with_capacity(per_step);
    let mut cached: Option<(usize, Vec<usize>)> = None;
    for j in 0..per_step {
        let g = step * per_step + j;
        let epoch = g / n;
        if cached.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let mut perm: Vec<usize> = (0..n).collect();
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ (epoch as u64).wrapping_mul(0x9e37_79b9));
            perm.shuffle(&mut rng);
            cached = Some((epoch, perm));
        }
        let (_, perm) = cached.as_ref().expect("permutation just built");
        out.push(perm[g % n]);
    }
    out
}

/// `obs` with Gaussian noise of `sigma_m` metres per axis on every arm's end-effector
/// position, drawn from `ChaCha8Rng(seed)` (a stream apart from the flow's).
fn proprio_noise(obs: &Observation, sigma_m: f64, seed: u64) -> Observation {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5052_4f50_5249_4f00);
    let mut out = obs.clone();
    for arm in &mut out.proprio {
        let t = &mut arm.ee_pose_base.translation.vector;
        for i in 0..3 {
            t[i] += sigma_m * rng.sample::<f64, _>(StandardNormal);
        }
    }
    out
}

/// The flow seed of slot `j` of step `step`.
fn sample_seed(seed: u64, step: usize, j: usize) -> u64 {
    seed.wrapping_mul(0x2545_f491_4f6c_dd1d)
        ^ ((step as u64) << 20)
        ^ (j as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// Splits episodes (by `origin.episode`, sorted) deterministically: every `k`-th episode
/// (`k = round(1 / held_out)`, starting from a seeded offset) is held out. Returns
/// `(train, held_out)`; with `held_out = 0` everything trains.
pub fn split_by_episode(
    samples: Vec<Sample>,
    held_out: f64,
    seed: u64,
) -> (Vec<Sample>, Vec<Sample>) {
    let mut episodes: Vec<String> = samples.iter().map(|s| s.origin.episode.clone()).collect();
    episodes.sort();
    episodes.dedup();
    if held_out <= 0.0 || episodes.len() < 2 {
        return (samples, Vec::new());
    }
    let k = ((1.0 / held_out).round() as usize).clamp(2, episodes.len());
    let offset = (seed as usize) % k;
    let test: Vec<&String> = episodes
        .iter()
        .enumerate()
        .filter(|(i, _)| i % k == offset)
        .map(|(_, e)| e)
        .collect();
    samples
        .into_iter()
        .partition(|s| !test.contains(&&s.origin.episode))
}

/// One slot of a step: its loss, loss terms, scaled gradients and timings.
struct SlotResult {
    loss: f64,
    parts: [f64; 3],
    grads: Vec<Option<Tensor>>,
    forward_ms: f64,
    backward_ms: f64,
}

/// A model being trained, with its variables and optimiser.
pub struct Trainer {
    cfg: GeomVlaConfig,
    varmap: VarMap,
    model: GeomVla,
    optimizer: AdamW,
    options: TrainOptions,
    step: usize,
    pretrained_vlm: bool,
    workers: usize,
}

fn file_err(path: &Path, message: impl std::fmt::Display) -> TrainError {
    TrainError::File {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

impl Trainer {
    /// A run of `cfg` starting from `init` (tensors by name; every variable of the model must
    /// be there with its shape), e.g. a seeded random initialisation or a stage-one
    /// checkpoint's weights.
    pub fn new(
        cfg: GeomVlaConfig,
        init: &HashMap<String, Tensor>,
        options: TrainOptions,
        pretrained_vlm: bool,
        device: &Device,
    ) -> Result<Self, TrainError> {
        options.validate()?;
        let stages = cfg.florence2.vision.depths.len();
        if options.frozen_vision_stages > stages {
            return Err(TrainError::Options(format!(
                "{} frozen vision stages: Florence-2's DaViT has {stages}",
                options.frozen_vision_stages
            )));
        }
        let varmap = VarMap::new();
        let model = GeomVla::new(
            &cfg,
            VarBuilder::from_varmap(&varmap, candle_core::DType::F32, device),
        )?
        .with_frozen_vlm(options.freeze_vlm)
        .with_frozen_trajectory(options.frozen_trajectory);
        // A frozen VLM's tokens are kept whole, so its resized pixels are needed only once;
        // with fixed first DaViT stages their output is kept instead; a VLM trained whole
        // re-encodes every step from the kept pixels.
        let model = if options.freeze_vlm {
            model.with_feature_cache()
        } else if options.frozen_vision_stages > 0 {
            model.with_frozen_vision_stages(options.frozen_vision_stages)
        } else {
            model.with_pixel_cache()
        };
        {
            let data = varmap.data().lock().expect("varmap lock");
            for (name, var) in data.iter() {
                let t = init.get(name).ok_or_else(|| {
                    TrainError::Data(format!("the initial weights have no tensor `{name}`"))
                })?;
                if t.shape() != var.shape() {
                    return Err(TrainError::Data(format!(
                        "initial tensor `{name}` is {:?}, the `{}` model wants {:?}",
                        t.shape(),
                        cfg.preset,
                        var.shape()
                    )));
                }
                var.set(&t.to_device(device)?)?;
            }
        }
        let optimizer = AdamW::new(
            trainable(&varmap, &options),
            AdamWParams {
                weight_decay: options.weight_decay,
                ..AdamWParams::default()
            },
        )?;
        Ok(Self {
            cfg,
            varmap,
            model,
            optimizer,
            options,
            step: 0,
            pretrained_vlm,
            workers: 1,
        })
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

    /// The model (its weights are the training variables).
    pub fn model(&self) -> &GeomVla {
        &self.model
    }

    /// The configuration (with the split's statistics).
    pub fn config(&self) -> &GeomVlaConfig {
        &self.cfg
    }

    /// The options.
    pub fn options(&self) -> &TrainOptions {
        &self.options
    }

    /// Optimiser steps done.
    pub fn step(&self) -> usize {
        self.step
    }

    /// Scalars the optimiser updates.
    pub fn trainable_parameters(&self) -> usize {
        self.optimizer.parameter_count()
    }

    /// Whether Florence-2 held pretrained weights when the run started.
    pub fn pretrained_vlm(&self) -> bool {
        self.pretrained_vlm
    }

    /// The weights by name.
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        self.varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect()
    }

    /// One sample's loss terms `(total, [flow, bce, joint])`.
    fn sample_loss(&self, s: &Sample, seed: u64) -> Result<(Tensor, [f64; 3]), TrainError> {
        let refused = |source: PolicyError| TrainError::Sample {
            origin: format!("{} frame {}", s.origin.episode, s.origin.frame),
            source,
        };
        match self.options.stage {
            Stage::Trajectory => {
                let tracks = s.tracks.as_ref().ok_or_else(|| {
                    TrainError::Data(format!(
                        "{} frame {} has no tracks for the trajectory stage",
                        s.origin.episode, s.origin.frame
                    ))
                })?;
                let l = self
                    .model
                    .trajectory_loss(&s.observation, tracks, seed)
                    .map_err(refused)?;
                let v = l.to_scalar::<f32>()? as f64;
                Ok((l, [v, 0.0, 0.0]))
            }
            Stage::Policy => {
                let noisy;
                let obs = if self.options.proprio_noise_m > 0.0 {
                    noisy = proprio_noise(&s.observation, self.options.proprio_noise_m, seed);
                    &noisy
                } else {
                    &s.observation
                };
                let l = self
                    .model
                    .action_loss(obs, &s.action, seed)
                    .map_err(refused)?;
                let flow = l.flow.to_scalar::<f32>()? as f64;
                let bce = l.bce.to_scalar::<f32>()? as f64;
                let joint = match &l.joint {
                    Some(j) => j.to_scalar::<f32>()? as f64,
                    None => 0.0,
                };
                Ok((l.total, [flow, bce, joint]))
            }
        }
    }

    /// Slot `j` of the current step: sample `s`'s loss and its gradients scaled by `scale`.
    fn slot(
        &self,
        s: &Sample,
        j: usize,
        vars: &[Var],
        scale: f64,
    ) -> Result<SlotResult, TrainError> {
        let t = Instant::now();
        let (total, parts) = self.sample_loss(s, sample_seed(self.options.seed, self.step, j))?;
        let forward_ms = ms(t);
        let t = Instant::now();
        let store = (total.clone() * scale)?.backward()?;
        // Detached: a gradient still carries the graph that computed it, and the moments
        // built from it would keep every step's activations alive.
        let grads = vars
            .iter()
            .map(|v| store.get(v.as_tensor()).map(Tensor::detach))
            .collect();
        Ok(SlotResult {
            loss: total.to_scalar::<f32>()? as f64,
            parts,
            grads,
            forward_ms,
            backward_ms: ms(t),
        })
    }

    /// Computes each step's samples on `workers` threads (default 1). The weights after a
    /// step are the same for any number of workers: the gradients are summed in slot order.
    pub fn with_workers(mut self, workers: usize) -> Self {
        self.workers = workers.max(1);
        self
    }

    /// One optimiser step over `samples` (the split); the step picks its own samples.
    pub fn train_step(&mut self, samples: &[Sample]) -> Result<StepReport, TrainError> {
        if samples.is_empty() {
            return Err(TrainError::Data("the training split is empty".into()));
        }
        let start = Instant::now();
        let mut times = StepTimes::default();
        let o = &self.options;
        let per_step = o.samples_per_step();
        let picked = batch_indices(o.seed, self.step, per_step, samples.len());
        times.data_ms += ms(start);
        let vars: Vec<Var> = self.optimizer.vars().map(|(_, v)| v.clone()).collect();
        let scale = 1.0 / per_step as f64;
        // Every slot's loss and gradients, computed on `workers` threads (slot j on worker
        // j mod workers); summed below in slot order, so the result does not depend on the
        // number of workers or on which finished first.
        let workers = self.workers.clamp(1, per_step);
        let (this, vars_ref, picked_ref) = (&*self, &vars, &picked);
        let mut slots: Vec<Option<Result<SlotResult, TrainError>>> =
            (0..per_step).map(|_| None).collect();
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers)
                .map(|w| {
                    scope.spawn(move || {
                        (w..picked_ref.len())
                            .step_by(workers)
                            .map(|j| {
                                let s = &samples[picked_ref[j]];
                                (j, this.slot(s, j, vars_ref, scale))
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            for done in handles.into_iter().filter_map(|h| h.join().ok()) {
                for (j, r) in done {
                    slots[j] = Some(r);
                }
            }
        });
        let mut grads: Vec<Option<Tensor>> = vec![None; vars.len()];
        let mut loss = 0.0;
        let mut terms = [0.0; 3];
        for slot in slots {
            // A slot is missing only when its worker panicked.
            let slot = slot.unwrap_or_else(|| {
                Err(TrainError::Data("a training worker thread panicked".into()))
            })?;
            times.forward_ms += slot.forward_ms;
            times.backward_ms += slot.backward_ms;
            for (acc, g) in grads.iter_mut().zip(slot.grads) {
                if let Some(g) = g {
                    *acc = Some(match acc.take() {
                        Some(a) => (a + g)?,
                        None => g,
                    });
                }
            }
            loss += slot.loss * scale;
            for (acc, p) in terms.iter_mut().zip(slot.parts) {
                *acc += p * scale;
            }
        }
        let [flow, bce, joint] = terms;
        let t = Instant::now();
        let grad_norm = clip_global_norm(&mut grads, o.clip_norm)?;
        let lr = o.schedule().at(self.step);
        self.optimizer.step(&grads, lr)?;
        times.optimizer_ms = ms(t);
        self.step += 1;
        let wall = start.elapsed().as_secs_f64();
        Ok(StepReport {
            step: self.step,
            lr,
            loss,
            flow,
            bce,
            joint,
            grad_norm,
            samples: per_step,
            times,
            samples_per_s: per_step as f64 / wall.max(1e-9),
        })
    }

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

    /// Trains until `options.steps` (or `stop` is raised), saving into `dir` every
    /// `checkpoint_every` steps and at the end, appending each step to `dir/metrics.csv` and
    /// handing it to `on_step`. Returns the last report (None if no step was left to take).
    pub fn run(
        &mut self,
        samples: &[Sample],
        dir: &Path,
        provenance: &BTreeMap<String, String>,
        stop: &AtomicBool,
        mut on_step: impl FnMut(&StepReport),
    ) -> Result<Option<StepReport>, TrainError> {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let mut metrics = MetricsCsv::open(&dir.join(METRICS_FILE), self.step)?;
        let mut last = None;
        while self.step < self.options.steps && !stop.load(Ordering::SeqCst) {
            let report = self.train_step(samples)?;
            metrics.push(&report)?;
            on_step(&report);
            let every = self.options.checkpoint_every;
            if every > 0 && self.step.is_multiple_of(every) && self.step < self.options.steps {
                self.save(dir, samples.len(), provenance)?;
            }
            last = Some(report);
        }
        self.save(dir, samples.len(), provenance)?;
        Ok(last)
    }
}

/// The variables `options` trains, sorted by name.
fn trainable(varmap: &VarMap, options: &TrainOptions) -> Vec<(String, Var)> {
    let mut v: Vec<(String, Var)> = varmap
        .data()
        .lock()
        .expect("varmap lock")
        .iter()
        .filter(|(k, _)| options.stage.trains(k, options))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// `metrics.csv`, kept to the steps the weights have seen: on resume, rows past the resumed
/// step (written after the last checkpoint) are dropped.
struct MetricsCsv {
    path: PathBuf,
    rows: Vec<String>,
}

impl MetricsCsv {
    fn open(path: &Path, step: usize) -> Result<Self, TrainError> {
        let rows = match std::fs::read_to_string(path) {
            Ok(text) => text
                .lines()
                .skip(1)
                .filter(|l| {
                    l.split(',')
                        .next()
                        .and_then(|s| s.parse::<usize>().ok())
                        .is_some_and(|s| s <= step)
                })
                .map(str::to_string)
                .collect(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(file_err(path, e)),
        };
        let csv = Self {
            path: path.to_path_buf(),
            rows,
        };
        csv.write()?;
        Ok(csv)
    }

    fn push(&mut self, r: &StepReport) -> Result<(), TrainError> {
        use std::io::Write;
        let row = r.csv_row();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(|e| file_err(&self.path, e))?;
        writeln!(f, "{row}").map_err(|e| file_err(&self.path, e))?;
        self.rows.push(row);
        Ok(())
    }

    fn write(&self) -> Result<(), TrainError> {
        let mut text = String::from(StepReport::CSV_HEADER);
        text.push('\n');
        for r in &self.rows {
            text.push_str(r);
            text.push('\n');
        }
        std::fs::write(&self.path, text).map_err(|e| file_err(&self.path, e))
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::ArmProprio;
    use nalgebra::{Isometry3, Vector3};

    fn options(stage: Stage, freeze_vlm: bool, frozen_vision_stages: usize) -> TrainOptions {
        TrainOptions {
            stage,
            steps: 1,
            batch_size: 1,
            grad_accum: 1,
            lr: 1e-3,
            warmup: 0,
            lr_floor: 0.1,
            weight_decay: 0.0,
            clip_norm: 0.0,
            seed: 0,
            checkpoint_every: 0,
            freeze_vlm,
            proprio_noise_m: 0.0,
            frozen_vision_stages,
            frozen_trajectory: false,
        }
    }

    #[test]
    fn fixed_vision_stages_leave_only_the_later_ones_and_the_rest_trained() {
        let p = Stage::Policy;
        let o = |freeze_vlm, stages| options(p, freeze_vlm, stages);
        for (name, fixed) in [
            ("florence2.vision_tower.convs.0.proj.weight", true),
            (
                "florence2.vision_tower.blocks.1.0.spatial_block.ffn.fc1.weight",
                true,
            ),
            ("florence2.vision_tower.convs.2.proj.weight", false),
            (
                "florence2.vision_tower.blocks.12.0.spatial_block.ffn.fc1.weight",
                false,
            ),
            ("florence2.image_projection", false),
            (
                "florence2.language_model.model.encoder.layers.0.fc1.weight",
                false,
            ),
            ("action.head.weight", false),
        ] {
            assert_eq!(p.trains(name, &o(false, 2)), !fixed, "{name}");
            assert!(p.trains(name, &o(false, 0)), "{name}");
        }
        assert!(!p.trains("florence2.image_projection", &o(true, 0)));
        let traj = options(Stage::Trajectory, false, 2);
        assert!(!Stage::Trajectory.trains("action.head.weight", &traj));
    }

    #[test]
    fn a_frozen_trajectory_denoiser_leaves_the_motion_fusion_and_action_denoiser_trained() {
        let frozen = TrainOptions {
            frozen_trajectory: true,
            ..options(Stage::Policy, true, 0)
        };
        let p = Stage::Policy;
        assert!(!p.trains("trajectory.decoder.0.attn.q.weight", &frozen));
        assert!(p.trains("motion.pool_k.weight", &frozen));
        assert!(p.trains("action.head.weight", &frozen));
        assert!(!p.trains("florence2.image_projection", &frozen));
        assert!(p.trains("trajectory.decoder.0.attn.q.weight", &options(p, true, 0)));
        // Stage one trains it: freezing it there is refused.
        let e = TrainOptions {
            frozen_trajectory: true,
            ..options(Stage::Trajectory, true, 0)
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("stage two"), "{e}");
    }

    #[test]
    fn proprio_noise_moves_only_the_positions_by_sigma_and_depends_on_the_seed() {
        let pose = Isometry3::new(Vector3::new(0.3, -0.1, 0.2), Vector3::new(0.1, 0.2, 0.3));
        let obs = Observation {
            views: Vec::new(),
            proprio: vec![ArmProprio {
                ee_pose_base: pose,
                gripper_open: 0.7,
            }],
            instruction: "stack".into(),
        };
        let sigma = 0.01;
        let n = 4000;
        let mut sum = Vector3::zeros();
        let mut sq = Vector3::zeros();
        for seed in 0..n {
            let noisy = proprio_noise(&obs, sigma, seed);
            let p = &noisy.proprio[0];
            assert_eq!(p.ee_pose_base.rotation, pose.rotation);
            assert_eq!(p.gripper_open, 0.7);
            assert_eq!(noisy.instruction, "stack");
            let d = p.ee_pose_base.translation.vector - pose.translation.vector;
            sum += d;
            sq += d.component_mul(&d);
        }
        let mean = sum / n as f64;
        let std = (sq / n as f64 - mean.component_mul(&mean)).map(f64::sqrt);
        for i in 0..3 {
            assert!(mean[i].abs() < 0.001, "axis {i} mean {}", mean[i]);
            assert!(
                (std[i] / sigma - 1.0).abs() < 0.05,
                "axis {i} std {}",
                std[i]
            );
        }
        let a = proprio_noise(&obs, sigma, 7).proprio[0].ee_pose_base;
        let b = proprio_noise(&obs, sigma, 7).proprio[0].ee_pose_base;
        let c = proprio_noise(&obs, sigma, 8).proprio[0].ee_pose_base;
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn batches_cover_every_sample_once_per_epoch_and_depend_only_on_the_seed() {
        let n = 10;
        let all: Vec<usize> = (0..5).flat_map(|s| batch_indices(3, s, 4, n)).collect();
        let mut first: Vec<usize> = all[..n].to_vec();
        first.sort();
        assert_eq!(first, (0..n).collect::<Vec<_>>());
        let mut second: Vec<usize> = all[n..2 * n].to_vec();
        second.sort();
        assert_eq!(second, (0..n).collect::<Vec<_>>());
        assert_ne!(all[..n], all[n..2 * n], "each epoch has its own order");
        assert_eq!(batch_indices(3, 4, 4, n), batch_indices(3, 4, 4, n));
        assert_ne!(batch_indices(3, 0, 4, n), batch_indices(4, 0, 4, n));
    }
}
