//! Export of recorded sessions as LeRobot v3.0 datasets, loadable by `lerobot` unchanged.
//!
//! ```text
//! meta/info.json                         features, fps, totals, path templates
//! meta/stats.json                        per feature: min max mean std count q01 q10 q50 q90 q99
//! meta/tasks.parquet                     task_index, indexed by task (the instruction)
//! meta/episodes/chunk-000/file-000.parquet   one row per episode: length, frame range,
//!                                        video spans, per-episode stats
//! data/chunk-000/file-NNN.parquet        one row per frame, one row group per episode
//! videos/observation.images.<cam>/chunk-000/file-NNN.mp4   H.264, episodes back to back
//! ```
//!
//! Frames lie on a grid of `fps` per second from each episode's first tick; the 50 Hz joint
//! streams are sampled and held onto it ([`source`]). `observation.state` holds the follower's
//! measured joint positions and `action` the joint targets sent, `<arm>_<joint>` named, left arm
//! first. Depth (optional) is an image feature of 16-bit PNGs in millimetres. Each run of
//! [`export()`] writes new `file-NNN` data and video files, so `append` never rewrites frames.

pub mod append;
pub mod error;
pub mod export;
pub mod frames;
pub mod layout;
pub mod source;
pub mod stats;
pub mod tables;
pub mod video;

pub use error::ExportError;
pub use export::{EpisodeSelection, ExportOptions, ExportProgress, ExportReport, export};
