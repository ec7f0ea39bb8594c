//! Repairing an episode cut off by a crash: everything up to its last complete chunk is
//! rewritten into a properly closed file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::WriteOptions;
use mcap::records::{MessageHeader, Metadata};

use super::error::EpisodeError;
use super::mcap_file::{finish_file, write_attachments, write_episode_meta};
use super::meta::{EPISODE_METADATA, EpisodeStatus};
use super::reader::EpisodeReader;

/// What [`recover`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct RecoveryReport {
    /// Whether the source was already closed cleanly (then the copy is just a rewrite).
    pub source_complete: bool,
    /// Bytes of the source after its last complete record (lost).
    pub lost_bytes: u64,
    /// Messages copied.
    pub messages: u64,
    /// Log time of the last message copied, nanoseconds (0 without messages).
    pub last_ns: u64,
    /// Damaged chunks (bad CRC or compression) that were skipped, by file offset.
    pub skipped_chunks: Vec<u64>,
    /// Damaged byte ranges `[start, end)` skipped up to the next intact record.
    pub skipped_ranges: Vec<(u64, u64)>,
    /// Log-time ranges `[first, last]` (nanoseconds) whose messages were lost: each skipped
    /// chunk's range, and the gap between the intact chunks around each skipped byte range.
    pub lost_time_ranges: Vec<(u64, u64)>,
    /// Messages lost per topic, where the skipped chunks' message indexes survived.
    pub lost_messages: BTreeMap<String, u64>,
}

/// Copies the readable part of episode `src` into a new, properly closed episode `dst`:
/// schemas, channels, every message of every intact chunk, the attachments and metadata, and
/// the `geomvla.episode` record with status `recovered` (unless `src` had finished). Damaged
/// chunks are skipped, damaged records are skipped up to the next intact one (MCAP's opcodes
/// and lengths let reading resynchronise), and the report says what was lost: byte ranges,
/// log-time ranges and, where the message indexes survived, messages per topic.
pub fn recover(src: &Path, dst: &Path) -> Result<RecoveryReport, EpisodeError> {
    let reader = EpisodeReader::open_salvaging(src)?;
    let mcap_err = |e| EpisodeError::mcap(dst, e);
    let file = File::create(dst).map_err(|e| EpisodeError::io(dst, e))?;
    let mut w = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .chunk_size(Some(8 << 20))
        .library(format!(
            "geomvla-recorder {} (recovered)",
            env!("CARGO_PKG_VERSION")
        ))
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(mcap_err)?;

    let mut schema_ids: BTreeMap<(String, String), u16> = BTreeMap::new();
    for c in reader.channels() {
        let key = (c.schema_name.clone(), c.schema_encoding.clone());
        let schema_id = match schema_ids.get(&key) {
            Some(&id) => id,
            None => {
                let id = w
                    .add_schema(&c.schema_name, &c.schema_encoding, &c.schema_data)
                    .map_err(mcap_err)?;
                schema_ids.insert(key, id);
                id
            }
        };
        w.add_channel_with_id(
            c.id,
            schema_id,
            &c.topic,
            &c.message_encoding,
            &BTreeMap::new(),
        )
        .map_err(mcap_err)?;
    }
    write_attachments(&mut w, reader.attachments(), dst)?;

    let mut messages = 0u64;
    let mut last_ns = 0u64;
    let mut skipped_chunks = Vec::new();
    let mut lost_time_ranges = Vec::new();
    let mut lost_messages: BTreeMap<String, u64> = BTreeMap::new();
    for chunk in 0..reader.chunk_count() {
        let msgs = match reader.chunk_messages(chunk) {
            Ok(m) => m,
            Err(EpisodeError::Corrupt { offset, .. }) => {
                let c = &reader.chunks()[chunk];
                skipped_chunks.push(offset);
                lost_time_ranges.push((c.start_ns, c.end_ns));
                for (&id, &(count, _, _)) in c.index.iter().flatten() {
                    let topic = reader.topic(id).unwrap_or("?").to_string();
                    *lost_messages.entry(topic).or_default() += count;
                }
                continue;
            }
            Err(e) => return Err(e),
        };
        for m in msgs {
            let header = MessageHeader {
                channel_id: m.channel.id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.log_time,
            };
            w.write_to_known_channel(&header, &m.data)
                .map_err(mcap_err)?;
            messages += 1;
            last_ns = last_ns.max(m.log_time);
        }
    }

    for (name, map) in reader.metadata_records() {
        if name != EPISODE_METADATA {
            w.write_metadata(&Metadata {
                name: name.clone(),
                metadata: map.clone(),
            })
            .map_err(mcap_err)?;
        }
    }
    let mut meta = reader.meta().clone();
    if meta.status != EpisodeStatus::Finished {
        meta.status = EpisodeStatus::Recovered;
    }
    write_episode_meta(&mut w, &meta, dst)?;
    finish_file(w, dst)?;

    // A skipped byte range lost the time range its chunk header claims, where that survived;
    // else what lies between the intact chunks around it.
    let chunks = reader.chunks();
    for &(start, end) in reader.skipped_ranges() {
        let range = reader.claimed_chunk_times(start).unwrap_or_else(|| {
            let before = chunks.iter().rev().find(|c| c.body.end <= start);
            let after = chunks.iter().find(|c| c.offset >= end);
            let from = before.map_or(0, |c| c.end_ns);
            let to = after.map_or(u64::MAX, |c| c.start_ns);
            (from.min(to), from.max(to))
        });
        lost_time_ranges.push(range);
    }
    lost_time_ranges.sort();
    Ok(RecoveryReport {
        source_complete: reader.is_complete(),
        lost_bytes: reader.file_len() - reader.valid_len(),
        messages,
        last_ns,
        skipped_chunks,
        skipped_ranges: reader.skipped_ranges().to_vec(),
        lost_time_ranges,
        lost_messages,
    })
}
