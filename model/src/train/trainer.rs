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

mod resume;

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

pub use super::batches::{batch_indices, split_by_episode};
pub use super::error::TrainError;
pub use super::metrics::METRICS_FILE;
pub use super::options::{Stage, TrainOptions};
pub use super::report::{StepReport, StepTimes};
pub use resume::{OPTIMIZER_FILE, TRAINING_FILE, TrainingRecord};

use super::batches::{proprio_noise, sample_seed};
use super::error::file_err;
use super::metrics::MetricsCsv;
use super::optim::{AdamW, AdamWParams, clip_global_norm};
use super::sample::Sample;
use crate::config::GeomVlaConfig;
use crate::policy::{GeomVla, PolicyError};
use crate::semantic::SemanticHead;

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
    /// The patch classifier of the semantic stage (`None` in the paper's two stages).
    semantic: Option<SemanticHead>,
    optimizer: AdamW,
    options: TrainOptions,
    step: usize,
    pretrained_vlm: bool,
    workers: usize,
}

impl Trainer {
    /// A run of `cfg` starting from `init` (tensors by name; every variable of the model must
    /// be there with its shape), e.g. a seeded random initialisation or a stage-one
    /// checkpoint's weights. The semantic stage's classifier starts at zero where `init` has
    /// none.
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
        .with_frozen_trajectory(options.frozen_trajectory)
        .with_feature_noise(options.feature_noise);
        let semantic = match options.stage {
            Stage::Semantic => Some(SemanticHead::new(
                cfg.florence2.hidden_size(),
                VarBuilder::from_varmap(&varmap, candle_core::DType::F32, device).pp("semantic"),
            )?),
            _ => None,
        };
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
                if name.starts_with("semantic.") && !init.contains_key(name) {
                    continue;
                }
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
            semantic,
            optimizer,
            options,
            step: 0,
            pretrained_vlm,
            workers: 1,
        })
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
            Stage::Semantic => {
                let labels = s.patch_labels.as_ref().ok_or_else(|| {
                    TrainError::Data(format!(
                        "{} frame {} has no patch labels for the semantic stage (it needs the \
                         body-id images of simulated episodes)",
                        s.origin.episode, s.origin.frame
                    ))
                })?;
                let head = self.semantic.as_ref().ok_or_else(|| {
                    TrainError::Options("the semantic stage was built without its head".into())
                })?;
                let l = self
                    .model
                    .semantic_loss(&s.observation, labels, head)
                    .map_err(refused)?;
                let classes = l.classes.to_scalar::<f32>()? as f64;
                let geometry = match &l.geometry {
                    Some(g) => g.to_scalar::<f32>()? as f64,
                    None => 0.0,
                };
                Ok((l.total, [classes, geometry, 0.0]))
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

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}
