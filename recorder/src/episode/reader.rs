//! `EpisodeReader`: opens an episode (complete or truncated by a crash), lists its channels,
//! and iterates its messages in time order from any time.
//!
//! The reader's parts: its state and chunk access (`reader_chunks`), the walk over the records
//! when opening (`reader_scan`), the time-ordered merge (`reader_merge`), and the channel and
//! message types (`raw_message`).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::Path;
use std::sync::Mutex;

use super::error::EpisodeError;
use super::mcap_file::EpisodeAttachment;
use super::meta::{EPISODE_METADATA, EpisodeMeta};
use super::reader_chunks::MAGIC;

pub use super::raw_message::{ChannelInfo, RawMessage};
pub use super::reader_chunks::EpisodeReader;
pub use super::reader_merge::Messages;

impl EpisodeReader {
    /// Opens an episode: walks its records, reads the metadata, attachments and message
    /// counts (from the message indexes, without decompressing the data). A file cut off by a
    /// crash (no summary, no footer) opens too, up to its last complete chunk: see
    /// [`EpisodeReader::is_complete`]. Chunk CRCs are checked when chunks are read; call
    /// [`EpisodeReader::verify`] to check them all.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        Self::open_with(path.as_ref(), false)
    }

    /// Like [`Self::open`], for recovery: a damaged record (a length that runs past the file
    /// or a record that does not parse) is skipped, and reading resynchronises at the next
    /// intact record; [`Self::skipped_ranges`] lists what was skipped.
    pub fn open_salvaging(path: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        Self::open_with(path.as_ref(), true)
    }

    /// Byte ranges `[start, end)` that [`Self::open_salvaging`] skipped over damage.
    pub fn skipped_ranges(&self) -> &[(u64, u64)] {
        &self.skipped
    }

    fn open_with(path: &Path, salvage: bool) -> Result<Self, EpisodeError> {
        let path = path.to_path_buf();
        let mut file = File::open(&path).map_err(|e| EpisodeError::io(&path, e))?;
        let file_len = file
            .metadata()
            .map_err(|e| EpisodeError::io(&path, e))?
            .len();
        let mut magic = [0u8; MAGIC.len()];
        if file_len < MAGIC.len() as u64 || file.read_exact(&mut magic).is_err() || magic != MAGIC {
            return Err(EpisodeError::NotMcap { path });
        }
        let mut r = Self {
            path,
            file: Mutex::new(file),
            file_len,
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            metadata: Vec::new(),
            attachments: Vec::new(),
            schemas: HashMap::new(),
            meta: placeholder_meta(),
            complete: false,
            valid_len: MAGIC.len() as u64,
            salvage,
            skipped: Vec::new(),
        };
        r.scan()?;
        r.count_messages()?;
        let record = r
            .metadata
            .iter()
            .rev()
            .find(|(name, _)| name == EPISODE_METADATA)
            .map(|(_, m)| m.clone())
            .ok_or_else(|| EpisodeError::NotEpisode {
                path: r.path.clone(),
            })?;
        r.meta = EpisodeMeta::from_metadata(&r.path, &record)?;
        Ok(r)
    }

    /// The file this reader opened.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The last `geomvla.episode` record in the file.
    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    /// Whether the file ends with a footer (closed cleanly). A truncated file reads up to its
    /// last complete record.
    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// Bytes up to the end of the last complete record (the file size when complete).
    pub fn valid_len(&self) -> u64 {
        self.valid_len
    }

    /// Size of the file in bytes.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// All channels in id order, with message counts and times.
    pub fn channels(&self) -> impl Iterator<Item = &ChannelInfo> {
        self.channels.values().map(|c| c.as_ref())
    }

    /// The channel on `topic`, if any.
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels().find(|c| c.topic == topic)
    }

    /// Every MCAP metadata record, in file order.
    pub fn metadata_records(&self) -> &[(String, BTreeMap<String, String>)] {
        &self.metadata
    }

    /// The attachments (URDFs, station config).
    pub fn attachments(&self) -> &[EpisodeAttachment] {
        &self.attachments
    }

    /// Time of the first and last message, nanoseconds; `None` without messages.
    pub fn time_range(&self) -> Option<(u64, u64)> {
        let with: Vec<&ChannelInfo> = self.channels().filter(|c| c.message_count > 0).collect();
        let first = with.iter().map(|c| c.first_ns).min()?;
        let last = with.iter().map(|c| c.last_ns).max()?;
        Some((first, last))
    }

    /// Reads and CRC-checks every chunk; the first damaged one is reported as
    /// [`EpisodeError::Corrupt`] with its offset.
    pub fn verify(&self) -> Result<(), EpisodeError> {
        for chunk in &self.chunks {
            self.chunk_records(chunk)?;
        }
        Ok(())
    }
}

/// Placeholder until the metadata record is parsed (never returned to callers).
fn placeholder_meta() -> EpisodeMeta {
    EpisodeMeta {
        episode: 0,
        task: String::new(),
        instruction: String::new(),
        robot: String::new(),
        station: String::new(),
        arms: Vec::new(),
        cameras: Vec::new(),
        control_hz: 0.0,
        camera_fps: 0.0,
        status: super::meta::EpisodeStatus::Recording,
        success: None,
        health: None,
    }
}
