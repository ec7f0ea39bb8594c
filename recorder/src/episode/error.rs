//! Errors of episode writing, reading, recovery and sessions.

use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong with an episode file or a session directory. Every variant
/// names the file it concerns.
#[derive(Debug, Error)]
pub enum EpisodeError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{path}: not an MCAP file (no MCAP magic at the start)")]
    NotMcap { path: PathBuf },
    /// The file is MCAP but carries no `geomvla.episode` metadata record.
    #[error("{path}: MCAP file but not a geomvla episode (no `geomvla.episode` metadata)")]
    NotEpisode { path: PathBuf },
    /// The MCAP structure is damaged where it cannot be a simple truncation.
    #[error("{path}: corrupt episode at byte {offset}: {message}")]
    Corrupt {
        path: PathBuf,
        offset: u64,
        message: String,
    },
    /// A message on a known channel does not decode as its schema.
    #[error("{path}: message on {topic} at {stamp_ns} ns does not decode: {message}")]
    Decode {
        path: PathBuf,
        topic: String,
        stamp_ns: u64,
        message: String,
    },
    /// The MCAP library refused an operation (the message carries its whole cause chain,
    /// e.g. the OS error under an MCAP I/O error).
    #[error("{path}: MCAP: {}", cause_chain(error))]
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
    /// The writer was configured inconsistently or fed data that does not match its config.
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    /// The writer thread stopped before the episode was finished.
    #[error("{path}: episode writer thread failed: {message}")]
    WriterThread { path: PathBuf, message: String },
    /// The session index has a line that does not parse.
    #[error("{path}:{line}: bad index entry: {message}")]
    Index {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

impl EpisodeError {
    /// Wraps an I/O error with the file it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// Wraps an MCAP error with the file it concerns.
    pub fn mcap(path: impl Into<PathBuf>, error: mcap::McapError) -> Self {
        Self::Mcap {
            path: path.into(),
            error,
        }
    }
}

/// `error: its source: the source's source …`.
fn cause_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut next = error.source();
    while let Some(e) = next {
        text += &format!(": {e}");
        next = e.source();
    }
    text
}
