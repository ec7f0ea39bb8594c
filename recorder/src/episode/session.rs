//! A session directory: numbered episode files and an index (`index.jsonl`, one JSON object
//! per recorded episode).

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::EpisodeError;
use super::health::Health;
use super::writer::EpisodeSummary;

/// File name of the session index.
pub const INDEX_FILE: &str = "index.jsonl";

/// One line of the session index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexEntry {
    /// Episode number.
    pub episode: u32,
    /// Episode file name, relative to the session directory.
    pub file: String,
    /// Task name.
    pub task: String,
    /// Instruction.
    pub instruction: String,
    /// Whether the demonstration succeeded.
    pub success: bool,
    /// Episode duration in seconds.
    pub duration_s: f64,
    /// Recording health.
    pub health: Health,
    /// Why recording stopped early: the episode writer's error (the file holds what was
    /// written up to its last closed chunk). Absent for an episode that ended normally.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl IndexEntry {
    /// The entry for a finished episode.
    pub fn from_summary(summary: &EpisodeSummary) -> Self {
        let m = &summary.meta;
        Self {
            episode: m.episode,
            file: summary
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            task: m.task.clone(),
            instruction: m.instruction.clone(),
            success: m.success.unwrap_or(false),
            duration_s: summary.duration_s,
            health: m.health.clone().unwrap_or_else(|| {
                Health::from_stamps(&[], m.control_hz, &Default::default(), m.camera_fps, 0)
            }),
            error: None,
        }
    }
}

/// The number of an episode file name, `episode_NNNNNN.mcap`.
fn episode_number(name: &str) -> Option<u32> {
    name.strip_prefix("episode_")?
        .strip_suffix(".mcap")?
        .parse()
        .ok()
}

/// A directory of episodes with its index.
#[derive(Clone, Debug)]
pub struct Session {
    dir: PathBuf,
    entries: Vec<IndexEntry>,
}

impl Session {
    /// Creates the directory (and parents) if needed and opens it; an existing session is
    /// opened as it is.
    pub fn create(dir: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|e| EpisodeError::io(dir, e))?;
        Self::open(dir)
    }

    /// Opens an existing session directory and reads its index (absent index: empty).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(EpisodeError::io(
                &dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "session directory not found"),
            ));
        }
        let index = dir.join(INDEX_FILE);
        let mut entries = Vec::new();
        match std::fs::read_to_string(&index) {
            Ok(text) => {
                for (i, line) in text.lines().enumerate() {
                    if line.trim().is_empty() {
                        continue;
                    }
                    let e: IndexEntry =
                        serde_json::from_str(line).map_err(|e| EpisodeError::Index {
                            path: index.clone(),
                            line: i + 1,
                            message: e.to_string(),
                        })?;
                    entries.push(e);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(EpisodeError::io(&index, e)),
        }
        Ok(Self { dir, entries })
    }

    /// The session directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The index entries in recording order.
    pub fn entries(&self) -> &[IndexEntry] {
        &self.entries
    }

    /// File name of episode `n`: `episode_NNNNNN.mcap`.
    pub fn file_name(n: u32) -> String {
        format!("episode_{n:06}.mcap")
    }

    /// Path of episode `n` in this session.
    pub fn episode_path(&self, n: u32) -> PathBuf {
        self.dir.join(Self::file_name(n))
    }

    /// Episode files in the directory that the index does not know, sorted: episodes cut off
    /// by a crash before they were indexed (`inspect FILE --recover OUT` repairs them). They
    /// are never overwritten: [`Self::next_episode`] numbers new episodes after them.
    pub fn unindexed(&self) -> Result<Vec<String>, EpisodeError> {
        let mut out = Vec::new();
        let list = std::fs::read_dir(&self.dir).map_err(|e| EpisodeError::io(&self.dir, e))?;
        for entry in list {
            let entry = entry.map_err(|e| EpisodeError::io(&self.dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if episode_number(&name).is_some() && !self.entries.iter().any(|e| e.file == name) {
                out.push(name);
            }
        }
        out.sort();
        Ok(out)
    }

    /// The next free episode number: one past the highest in the index or on disk.
    pub fn next_episode(&self) -> Result<u32, EpisodeError> {
        let mut next = self
            .entries
            .iter()
            .map(|e| e.episode + 1)
            .max()
            .unwrap_or(0);
        let list = std::fs::read_dir(&self.dir).map_err(|e| EpisodeError::io(&self.dir, e))?;
        for entry in list {
            let entry = entry.map_err(|e| EpisodeError::io(&self.dir, e))?;
            if let Some(n) = episode_number(&entry.file_name().to_string_lossy()) {
                next = next.max(n + 1);
            }
        }
        Ok(next)
    }

    /// Appends an entry to the index (replacing an entry of the same episode).
    pub fn add(&mut self, entry: IndexEntry) -> Result<(), EpisodeError> {
        if self.entries.iter().any(|e| e.episode == entry.episode) {
            self.entries.retain(|e| e.episode != entry.episode);
            self.entries.push(entry);
            return self.rewrite_index();
        }
        let index = self.dir.join(INDEX_FILE);
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&index)
            .map_err(|e| EpisodeError::io(&index, e))?;
        let line = serde_json::to_string(&entry).expect("index entries serialize");
        writeln!(f, "{line}").map_err(|e| EpisodeError::io(&index, e))?;
        self.entries.push(entry);
        Ok(())
    }

    /// Discards episode `n` (to re-record it): deletes its file and its index entry.
    pub fn discard(&mut self, n: u32) -> Result<(), EpisodeError> {
        let path = self.episode_path(n);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(EpisodeError::io(&path, e)),
        }
        if self.entries.iter().any(|e| e.episode == n) {
            self.entries.retain(|e| e.episode != n);
            self.rewrite_index()?;
        }
        Ok(())
    }

    /// Rewrites the whole index atomically (write to a temporary file, then rename).
    fn rewrite_index(&self) -> Result<(), EpisodeError> {
        let index = self.dir.join(INDEX_FILE);
        let tmp = self.dir.join(format!("{INDEX_FILE}.tmp"));
        let mut text = String::new();
        for e in &self.entries {
            text.push_str(&serde_json::to_string(e).expect("index entries serialize"));
            text.push('\n');
        }
        std::fs::write(&tmp, text).map_err(|e| EpisodeError::io(&tmp, e))?;
        std::fs::rename(&tmp, &index).map_err(|e| EpisodeError::io(&index, e))
    }
}
