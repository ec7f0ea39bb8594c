//! The state of an open [`EpisodeReader`]: the file, its channels and the chunk table the scan
//! found, and reading one chunk (its records, decompressed and CRC-checked, or its messages).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use mcap::records::{Record, op};

use super::chunk_decode::chunk_records;
use super::error::EpisodeError;
use super::mcap_file::EpisodeAttachment;
use super::meta::EpisodeMeta;
use super::raw_message::{ChannelInfo, RawMessage};

/// MCAP magic bytes at both ends of a file.
pub(super) const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A chunk found by the top-level scan.
#[derive(Clone, Debug)]
pub(crate) struct ChunkEntry {
    /// Offset of the chunk record (its opcode) in the file.
    pub offset: u64,
    /// Byte range of the record body in the file.
    pub body: std::ops::Range<u64>,
    pub start_ns: u64,
    pub end_ns: u64,
    /// Per channel (count, first, last) from the message index records after the chunk;
    /// `None` when none followed it.
    pub index: Option<BTreeMap<u16, (u64, u64, u64)>>,
}

/// An episode file opened for reading. Chunks are read from the file when needed: memory
/// holds the chunks being merged, not the file.
pub struct EpisodeReader {
    pub(super) path: PathBuf,
    pub(super) file: Mutex<File>,
    pub(super) file_len: u64,
    pub(super) channels: BTreeMap<u16, Arc<ChannelInfo>>,
    pub(super) chunks: Vec<ChunkEntry>,
    pub(super) metadata: Vec<(String, BTreeMap<String, String>)>,
    pub(super) attachments: Vec<EpisodeAttachment>,
    pub(super) schemas: HashMap<u16, (String, String, Vec<u8>)>,
    pub(super) meta: EpisodeMeta,
    pub(super) complete: bool,
    pub(super) valid_len: u64,
    /// Recovery mode: a damaged record is skipped up to the next intact one.
    pub(super) salvage: bool,
    /// Byte ranges skipped that way.
    pub(super) skipped: Vec<(u64, u64)>,
}

impl EpisodeReader {
    /// Messages in file order, chunk by chunk (what [`super::recover`] copies).
    pub(crate) fn chunk_messages(&self, chunk: usize) -> Result<Vec<RawMessage>, EpisodeError> {
        self.decode_chunk(&self.chunks[chunk])
    }

    pub(crate) fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    /// The chunks the scan found, in file order.
    pub(crate) fn chunks(&self) -> &[ChunkEntry] {
        &self.chunks
    }

    /// The log-time range a damaged chunk at `offset` claims in its header, if the record
    /// there is a chunk and its start and end times survived in order.
    pub(crate) fn claimed_chunk_times(&self, offset: u64) -> Option<(u64, u64)> {
        if offset + 25 > self.file_len {
            return None;
        }
        let head = self.read_at(offset, 25).ok()?;
        let start = u64::from_le_bytes(head[9..17].try_into().ok()?);
        let end = u64::from_le_bytes(head[17..25].try_into().ok()?);
        (head[0] == op::CHUNK && start <= end).then_some((start, end))
    }

    /// The topic of channel `id`, if the file declares it.
    pub(crate) fn topic(&self, id: u16) -> Option<&str> {
        self.channels.get(&id).map(|c| c.topic.as_str())
    }

    /// Reads `len` bytes at `offset`.
    pub(super) fn read_at(&self, offset: u64, len: usize) -> Result<Vec<u8>, EpisodeError> {
        let mut buf = vec![0; len];
        let mut file = self.file.lock().unwrap_or_else(|p| p.into_inner());
        file.seek(SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(&mut buf))
            .map_err(|e| EpisodeError::io(&self.path, e))?;
        Ok(buf)
    }

    /// The records of one chunk, decompressed and CRC-checked.
    pub(super) fn chunk_records(
        &self,
        chunk: &ChunkEntry,
    ) -> Result<Vec<Record<'static>>, EpisodeError> {
        let body = self.read_at(
            chunk.body.start,
            (chunk.body.end - chunk.body.start) as usize,
        )?;
        chunk_records(&body).map_err(|e| self.corrupt(chunk.offset, e))
    }

    /// The messages of one chunk in file order.
    pub(super) fn decode_chunk(&self, chunk: &ChunkEntry) -> Result<Vec<RawMessage>, EpisodeError> {
        let mut out = Vec::new();
        for record in self.chunk_records(chunk)? {
            if let Record::Message { header, data } = record {
                let channel = self.channels.get(&header.channel_id).ok_or_else(|| {
                    self.corrupt(
                        chunk.offset,
                        format!("unknown channel {}", header.channel_id),
                    )
                })?;
                out.push(RawMessage {
                    channel: channel.clone(),
                    sequence: header.sequence,
                    log_time: header.log_time,
                    data: data.into_owned(),
                });
            }
        }
        Ok(out)
    }

    pub(super) fn corrupt(&self, offset: u64, message: String) -> EpisodeError {
        EpisodeError::Corrupt {
            path: self.path.clone(),
            offset,
            message,
        }
    }
}
