//! Errors of the viewer: each names the file, checkpoint or value at fault.

use std::path::PathBuf;

use geomvla_model::checkpoint::CheckpointError;
use geomvla_recorder::episode::EpisodeError;
use thiserror::Error;

/// Everything that can go wrong while turning episodes and predictions into debug frames.
#[derive(Debug, Error)]
pub enum ViewerError {
    /// Reading the episode failed (the message already carries its cause).
    #[error("{0}")]
    Episode(EpisodeError),
    /// Loading the checkpoint failed (the message already carries its cause).
    #[error("{0}")]
    Checkpoint(CheckpointError),
    /// The episode and the checkpoint do not fit together, or a step lacks data.
    #[error("{path}: {message}")]
    Mismatch { path: PathBuf, message: String },
    /// The policy refused the observation.
    #[error("policy ({checkpoint}): {message}")]
    Policy {
        checkpoint: PathBuf,
        message: String,
    },
    /// The Rerun sink could not be opened.
    #[error("rerun sink `{sink}`: {message}")]
    Sink { sink: String, message: String },
    /// The simulated station failed.
    #[error("simulated station: {0}")]
    Sim(String),
    /// The robot refused a command or stopped answering.
    #[error("robot: {0}")]
    Robot(String),
    /// Training samples could not be built: the file or folder at fault (an episode, a session
    /// folder, a pseudo-label file) and what is wrong with it.
    #[error("{path}: {message}")]
    TrainingData { path: PathBuf, message: String },
}

impl From<EpisodeError> for ViewerError {
    fn from(e: EpisodeError) -> Self {
        Self::Episode(e)
    }
}

impl From<CheckpointError> for ViewerError {
    fn from(e: CheckpointError) -> Self {
        Self::Checkpoint(e)
    }
}

/// A [`ViewerError::TrainingData`] naming `path`.
pub(crate) fn data_error(path: &std::path::Path, message: String) -> ViewerError {
    ViewerError::TrainingData {
        path: path.to_path_buf(),
        message,
    }
}
