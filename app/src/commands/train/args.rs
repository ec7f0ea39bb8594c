//! The arguments of `geomvla train`: the stage, the data, the run's settings and the value
//! enums of its options.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use geomvla_viewer::training_samples::ActionSource;

/// `--stage`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum StageArg {
    /// Stage one: the trajectory denoiser.
    Traj,
    /// Stage two: the whole policy with the action loss.
    Policy,
    /// Before stage one (not in the paper): Florence-2 learns what each patch shows from the
    /// simulator's body-id images (and, with body poses, each object's image heading and
    /// centre), a stand-in for pretrained weights.
    Semantic,
}

/// `--vlm`: what happens to Florence-2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum VlmArg {
    /// Frozen in stage one when it holds pretrained weights (the paper), trained otherwise.
    Auto,
    /// Never updated.
    Frozen,
    /// Always updated.
    Trained,
}

/// `--trajectory`: what stage two does with stage one's trajectory denoiser.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TrajectoryArg {
    /// Trained on with the action loss (the paper).
    Trained,
    /// Kept as stage one left it; with `--vlm frozen` each sample's motion stage is computed
    /// once (about the without-motion ablation's speed).
    Frozen,
}

/// `--tracks`: where stage one's target tracks come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TracksArg {
    /// Exact tracks from the simulator's recorded body poses and body-id images.
    Sim,
    /// SpatialTrackerV2 `.npz` pseudo-labels under `--tracks-dir`.
    Spatialtracker,
}

/// `--actions`: which joints the demonstrated action chunk is read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ActionsArg {
    /// The follower's measured joints at the next steps (what it did).
    Follower,
    /// The leader's joints from this step on, through the teleop mapping (what the follower
    /// was told; the ALOHA/ACT convention, and the expert's own path with `--expert-noise`).
    Leader,
}

impl From<ActionsArg> for ActionSource {
    fn from(a: ActionsArg) -> Self {
        match a {
            ActionsArg::Follower => ActionSource::Follower,
            ActionsArg::Leader => ActionSource::Leader,
        }
    }
}

/// `geomvla train` arguments.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// `traj` (stage one) or `policy` (stage two).
    #[arg(long, value_enum)]
    pub stage: Option<StageArg>,
    /// Session directories (or episode files) to train on (repeatable).
    #[arg(long = "data", value_name = "DIR")]
    pub data: Vec<PathBuf>,
    /// Checkpoint directory to write (and, with `--resume`, to continue).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run saved in `--out` exactly where it stopped.
    #[arg(long)]
    pub resume: bool,
    /// Preset of a new run (default `sim`; with `--init`, it must match the checkpoint's).
    #[arg(long)]
    pub preset: Option<String>,
    /// Start from this checkpoint's weights and configuration (stage two: the stage-one run).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Ablation variant of a new run (`full`, `without_motion`, …).
    #[arg(long, default_value = "full")]
    pub ablation: String,
    /// GeomVLA-JA: add the joint-angle denoiser (seeded new weights when `--init` has none)
    /// and train it on the demonstrated joints with the action loss.
    #[arg(long)]
    pub joint_angles: bool,
    /// New runs: Florence-2's last stage at twice the resolution, a patch grid of twice the
    /// preset's per side (the `sim` preset: 24×24 instead of 12×12, a 640×480 view's scene
    /// tokens 27×20 px instead of 53×40).
    #[arg(long)]
    pub fine_patches: bool,
    /// Privileged-state diagnostic (not the paper's policy): the action denoiser also reads
    /// one token per task object at its exact pose, from the simulator's recorded body poses
    /// (the value: object slots, e.g. 2 for stack_blocks). Such a policy runs only on the
    /// simulator (`eval sim`); it tells perception failures from control ones.
    #[arg(long, default_value_t = 0)]
    pub privileged_objects: usize,
    /// The action denoiser also reads where each scene token is: its base-frame position,
    /// through a learned linear map, added to its features (`ActionConfig::context_positions`;
    /// 3D RoPE alone puts positions in the attention scores only). New runs, or an `--init`
    /// checkpoint without it (the map starts from seeded weights).
    #[arg(long)]
    pub context_positions: bool,
    /// Optimiser steps of the run.
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// Micro-batches per optimiser step.
    #[arg(long, default_value_t = 1)]
    pub grad_accum: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Warm-up steps.
    #[arg(long, default_value_t = 50)]
    pub warmup: usize,
    /// Final learning rate as a fraction of `--lr`.
    #[arg(long, default_value_t = 0.1)]
    pub lr_floor: f64,
    /// Stage two: Gaussian noise (metres, per axis) on each sample's proprioceptive
    /// end-effector position, drawn afresh every step; the chunk's target poses stay as
    /// recorded, so the policy learns to steer back to the demonstration
    #[arg(long, default_value_t = 0.0)]
    pub proprio_noise: f64,
    /// Stage two: Gaussian noise on the scene tokens the action denoiser reads, as a fraction
    /// of each token's spread over its channels, drawn afresh every step, so the chunk cannot
    /// hang on feature details that camera noise or JPEG change
    #[arg(long, default_value_t = 0.0)]
    pub feature_noise: f64,
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f64,
    /// Global gradient-norm bound (0: off).
    #[arg(long, default_value_t = 1.0)]
    pub clip_norm: f64,
    /// Seed of the initial weights, batch order and flow noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Save every this many steps (and on Ctrl-C and at the end).
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// What happens to Florence-2.
    #[arg(long, value_enum, default_value = "auto")]
    pub vlm: VlmArg,
    /// With Florence-2 trained: keep DaViT's first K stages fixed, their output computed once
    /// per image, and train the later stages, the projector and the encoder.
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub vlm_frozen_stages: usize,
    /// Stage two: what happens to stage one's trajectory denoiser.
    #[arg(long, value_enum, default_value = "trained")]
    pub trajectory: TrajectoryArg,
    /// One sample every N front-camera frames.
    #[arg(long, default_value_t = 3)]
    pub frame_stride: usize,
    /// Where the demonstrated action chunks come from (give the same with `--resume`).
    #[arg(long, value_enum, default_value = "follower")]
    pub actions: ActionsArg,
    /// Track source of stage one.
    #[arg(long, value_enum, default_value = "sim")]
    pub tracks: TracksArg,
    /// Folder of SpatialTrackerV2 pseudo-labels (`--tracks spatialtracker`).
    #[arg(long)]
    pub tracks_dir: Option<PathBuf>,
    /// Threads decoding episodes.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Samples of a step computed at once, one thread each (default: the machine's cores).
    /// Changes only the speed: the weights after each step are the same for any value.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Stream the metrics to Rerun: spawn, connect[=URL], save=FILE.rrd, serve.
    #[arg(long)]
    pub rerun: Option<geomvla_viewer::rerun_log::SinkSpec>,
    /// Extra provenance saved with the checkpoint, `KEY=VALUE` (e.g. how the data was
    /// recorded; repeatable).
    #[arg(long = "provenance", value_name = "KEY=VALUE")]
    pub provenance: Vec<String>,
}
