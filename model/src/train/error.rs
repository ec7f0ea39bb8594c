//! Training errors, and the helper naming the file a file error is about.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::checkpoint::CheckpointError;
use crate::policy::PolicyError;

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

/// A [`TrainError::File`] about `path`.
pub(super) fn file_err(path: &Path, message: impl std::fmt::Display) -> TrainError {
    TrainError::File {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}
