//! Errors of a LeRobot export; every variant names the file or directory it concerns.

use std::path::PathBuf;

use thiserror::Error;

use crate::episode::EpisodeError;

/// What can stop an export. Nothing that looks like a dataset is left behind after any of them.
#[derive(Debug, Error)]
pub enum ExportError {
    /// An episode or session could not be read.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The input cannot be exported as asked (no episodes, a missing camera, a mismatch with
    /// the dataset being appended to, …).
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },
    /// Encoding or writing an output file failed.
    #[error("{path}: {message}")]
    Output { path: PathBuf, message: String },
}

impl ExportError {
    /// An [`ExportError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }

    /// An [`ExportError::Input`] for `path`.
    pub fn input(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Input {
            path: path.into(),
            message: message.into(),
        }
    }

    /// An [`ExportError::Output`] for `path`, from any displayable error.
    pub fn output(path: impl Into<PathBuf>) -> impl FnOnce(String) -> Self {
        let path = path.into();
        move |message| Self::Output { path, message }
    }
}
