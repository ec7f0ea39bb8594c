//! Training GeomVLA: samples, normalisation statistics, the optimiser and its schedule, and
//! the paper's two-stage training loop.

mod batches;
mod error;
mod metrics;
pub mod optim;
mod options;
mod report;
pub mod sample;
pub mod schedule;
pub mod stats;
pub mod trainer;

pub use optim::{AdamW, AdamWParams, clip_global_norm, global_norm};
pub use sample::{Sample, SampleOrigin};
pub use schedule::LrSchedule;
pub use stats::{StatsUpdate, action_bounds, apply_stats, displacement_stats};
pub use trainer::{
    METRICS_FILE, OPTIMIZER_FILE, Stage, StepReport, StepTimes, TRAINING_FILE, TrainError,
    TrainOptions, Trainer, TrainingRecord, batch_indices, split_by_episode,
};
