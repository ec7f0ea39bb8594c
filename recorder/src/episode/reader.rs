//! `EpisodeReader`: opens an episode (complete or truncated by a crash), lists its channels,
//! and iterates its messages in time order from any time.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap, VecDeque};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use mcap::records::{Record, op};
use prost::{Message, Name};

use super::chunk_decode::chunk_records;
use super::error::EpisodeError;
use super::meta::{EPISODE_METADATA, EpisodeMeta};
use super::record_bounds::check_lengths;
use super::resync;
use super::writer::EpisodeAttachment;

/// MCAP magic bytes at both ends of a file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A channel of an episode with what was recorded on it.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic, for example `/cam_high/color`.
    pub topic: String,
    /// Schema name, for example `foxglove.CompressedImage`.
    pub schema_name: String,
    /// Schema encoding (`protobuf`).
    pub schema_encoding: String,
    /// Serialized schema (for protobuf: a `FileDescriptorSet`).
    pub schema_data: Vec<u8>,
    /// Message encoding (`protobuf`).
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
    /// Log time of the first message, nanoseconds (0 when empty).
    pub first_ns: u64,
    /// Log time of the last message, nanoseconds (0 when empty).
    pub last_ns: u64,
}

impl ChannelInfo {
    /// Mean message rate in Hz, `(n - 1) / (last - first)`; 0 with fewer than two messages.
    pub fn rate_hz(&self) -> f64 {
        if self.message_count < 2 || self.last_ns <= self.first_ns {
            return 0.0;
        }
        (self.message_count - 1) as f64 / ((self.last_ns - self.first_ns) as f64 / 1e9)
    }
}

/// One message with its channel.
#[derive(Clone, Debug)]
pub struct RawMessage {
    /// The channel it was recorded on.
    pub channel: Arc<ChannelInfo>,
    /// Per-channel sequence number.
    pub sequence: u32,
    /// Log time, nanoseconds.
    pub log_time: u64,
    /// Serialized protobuf message.
    pub data: Vec<u8>,
}

impl RawMessage {
    /// Decodes the message as `M`, which must be the channel's schema.
    pub fn decode<M: Message + Name + Default>(&self, path: &Path) -> Result<M, EpisodeError> {
        let err = |message: String| EpisodeError::Decode {
            path: path.to_path_buf(),
            topic: self.channel.topic.clone(),
            stamp_ns: self.log_time,
            message,
        };
        if self.channel.schema_name != M::full_name() {
            return Err(err(format!(
                "schema is `{}`, not `{}`",
                self.channel.schema_name,
                M::full_name()
            )));
        }
        M::decode(self.data.as_slice()).map_err(|e| err(e.to_string()))
    }
}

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
    path: PathBuf,
    file: Mutex<File>,
    file_len: u64,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    chunks: Vec<ChunkEntry>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    attachments: Vec<EpisodeAttachment>,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    meta: EpisodeMeta,
    complete: bool,
    valid_len: u64,
    /// Recovery mode: a damaged record is skipped up to the next intact one.
    salvage: bool,
    /// Byte ranges skipped that way.
    skipped: Vec<(u64, u64)>,
}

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

    /// All messages in log-time order (ties in file order).
    pub fn messages(&self) -> Messages<'_> {
        self.messages_from(0)
    }

    /// Messages with log time `>= start_ns`, in log-time order: seeks to the first chunk that
    /// can hold one.
    pub fn messages_from(&self, start_ns: u64) -> Messages<'_> {
        let mut order: Vec<usize> = (0..self.chunks.len())
            .filter(|&i| self.chunks[i].end_ns >= start_ns)
            .collect();
        order.sort_by_key(|&i| (self.chunks[i].start_ns, self.chunks[i].offset));
        Messages {
            reader: self,
            order: order.into(),
            open: Vec::new(),
            heap: BinaryHeap::new(),
            start_ns,
            failed: false,
        }
    }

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

    /// Walks the top-level records: chunks are located (only their time range is read),
    /// schemas, channels, metadata and attachments are parsed, index records skipped.
    fn scan(&mut self) -> Result<(), EpisodeError> {
        let len = self.file_len;
        let mut pos = MAGIC.len() as u64;
        let mut first = true;
        while pos + 9 <= len {
            let head = self.read_at(pos, 9)?;
            let opcode = head[0];
            let rec_len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
            let body_start = pos + 9;
            let Some(body_end) = body_start.checked_add(rec_len).filter(|&e| e <= len) else {
                // Cut off by a crash, or (when recovering) a damaged length field.
                match self.resync(pos)? {
                    Some(next) => {
                        pos = next;
                        continue;
                    }
                    None => break,
                }
            };
            if first && opcode != op::HEADER {
                return Err(self.corrupt(pos, "first record is not an MCAP header".into()));
            }
            first = false;
            let wanted = matches!(
                opcode,
                op::HEADER
                    | op::FOOTER
                    | op::SCHEMA
                    | op::CHANNEL
                    | op::MESSAGE
                    | op::METADATA
                    | op::ATTACHMENT
                    | op::MESSAGE_INDEX
            );
            if opcode == op::CHUNK {
                if rec_len < 16 {
                    if let Some(next) = self.resync(pos)? {
                        pos = next;
                        continue;
                    }
                    return Err(self.corrupt(pos, "chunk record too short".into()));
                }
                let times = self.read_at(body_start, 16)?;
                self.chunks.push(ChunkEntry {
                    offset: pos,
                    body: body_start..body_end,
                    start_ns: u64::from_le_bytes(times[..8].try_into().expect("8 bytes")),
                    end_ns: u64::from_le_bytes(times[8..].try_into().expect("8 bytes")),
                    index: None,
                });
            } else if wanted {
                let body = self.read_at(body_start, rec_len as usize)?;
                let parsed = check_lengths(opcode, &body)
                    .and_then(|()| mcap::parse_record(opcode, &body).map_err(|e| e.to_string()));
                let record = match parsed {
                    Ok(r) => r.into_owned(),
                    // A record that fits but does not parse is damage, not truncation, unless
                    // nothing follows it.
                    Err(_) if body_end == len => break,
                    Err(e) => match self.resync(pos)? {
                        Some(next) => {
                            pos = next;
                            continue;
                        }
                        None => return Err(self.corrupt(pos, e)),
                    },
                };
                match record {
                    Record::Schema { header, data } => {
                        self.schema(header.id, &header.name, &header.encoding, &data)
                    }
                    Record::Channel(c) => self.channel_record(c)?,
                    Record::Message { .. } => {
                        return Err(self.corrupt(
                            pos,
                            "message outside a chunk (episodes are always chunked)".into(),
                        ));
                    }
                    Record::Metadata(m) => self.metadata.push((m.name, m.metadata)),
                    Record::Attachment { header, data, .. } => {
                        self.attachments.push(EpisodeAttachment {
                            name: header.name,
                            media_type: header.media_type,
                            data: data.into_owned(),
                        })
                    }
                    Record::MessageIndex(ix) => {
                        // An index after skipped damage may belong to a lost chunk.
                        let skip_after = self.skipped.last().map(|&(_, end)| end);
                        if let Some(chunk) = self.chunks.last_mut()
                            && !ix.records.is_empty()
                            && skip_after.is_none_or(|end| end <= chunk.offset)
                        {
                            let first = ix.records.iter().map(|r| r.log_time).min();
                            let last = ix.records.iter().map(|r| r.log_time).max();
                            let e = chunk.index.get_or_insert_with(BTreeMap::new);
                            e.insert(
                                ix.channel_id,
                                (
                                    ix.records.len() as u64,
                                    first.unwrap_or(0),
                                    last.unwrap_or(0),
                                ),
                            );
                        }
                    }
                    Record::Footer(_) => {
                        self.complete = true;
                        self.valid_len = (body_end + MAGIC.len() as u64).min(len);
                        return Ok(());
                    }
                    _ => {}
                }
            }
            self.valid_len = body_end;
            pos = body_end;
        }
        if first {
            return Err(self.corrupt(MAGIC.len() as u64, "no complete MCAP header".into()));
        }
        Ok(())
    }

    /// When salvaging, the next intact record after the damaged one at `pos` (recording the
    /// skipped range); `None` otherwise or when none follows.
    fn resync(&mut self, pos: u64) -> Result<Option<u64>, EpisodeError> {
        if !self.salvage {
            return Ok(None);
        }
        let read = |offset: u64, len: usize| self.read_at(offset, len);
        let next = resync::next_record(&read, self.file_len, pos + 1)?;
        if let Some(next) = next {
            self.skipped.push((pos, next));
        }
        Ok(next)
    }

    /// Reads `len` bytes at `offset`.
    fn read_at(&self, offset: u64, len: usize) -> Result<Vec<u8>, EpisodeError> {
        let mut buf = vec![0; len];
        let mut file = self.file.lock().unwrap_or_else(|p| p.into_inner());
        file.seek(SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(&mut buf))
            .map_err(|e| EpisodeError::io(&self.path, e))?;
        Ok(buf)
    }

    fn schema(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) {
        self.schemas
            .insert(id, (name.to_string(), encoding.to_string(), data.to_vec()));
    }

    fn channel_record(&mut self, c: mcap::records::Channel) -> Result<(), EpisodeError> {
        if self.channels.contains_key(&c.id) {
            return Ok(());
        }
        let (schema_name, schema_encoding, schema_data) = match c.schema_id {
            0 => Default::default(),
            id => self.schemas.get(&id).cloned().ok_or_else(|| {
                self.corrupt(0, format!("channel {} uses unknown schema {id}", c.topic))
            })?,
        };
        self.channels.insert(
            c.id,
            Arc::new(ChannelInfo {
                id: c.id,
                topic: c.topic,
                schema_name,
                schema_encoding,
                schema_data,
                message_encoding: c.message_encoding,
                message_count: 0,
                first_ns: 0,
                last_ns: 0,
            }),
        );
        Ok(())
    }

    /// Counts messages per channel from the message index records that follow each chunk,
    /// decompressing only the chunks without a (trustworthy) index: the ones holding schema
    /// and channel records, and the last chunk of a truncated file. Chunk CRCs are checked
    /// when a chunk is read ([`EpisodeReader::verify`] reads them all).
    fn count_messages(&mut self) -> Result<(), EpisodeError> {
        let mut counts: BTreeMap<u16, (u64, u64, u64)> = BTreeMap::new();
        let mut add = |id: u16, n: u64, first: u64, last: u64| {
            let e = counts.entry(id).or_insert((0, u64::MAX, 0));
            e.0 += n;
            e.1 = e.1.min(first);
            e.2 = e.2.max(last);
        };
        let n_chunks = self.chunks.len();
        for i in 0..n_chunks {
            let chunk = self.chunks[i].clone();
            let trusted = chunk.index.as_ref().filter(|ix| {
                (self.complete || i + 1 < n_chunks)
                    && ix.keys().all(|id| self.channels.contains_key(id))
            });
            if let Some(ix) = trusted {
                for (&id, &(n, first, last)) in ix {
                    add(id, n, first, last);
                }
                continue;
            }
            let records = match self.chunk_records(&chunk) {
                Ok(r) => r,
                // Recovery skips a damaged chunk (and reports it) instead of refusing the file.
                Err(EpisodeError::Corrupt { .. }) if self.salvage => continue,
                Err(e) => return Err(e),
            };
            for record in records {
                match record {
                    Record::Schema { header, data } => {
                        self.schema(header.id, &header.name, &header.encoding, &data)
                    }
                    Record::Channel(c) => self.channel_record(c)?,
                    Record::Message { header, .. } => {
                        add(header.channel_id, 1, header.log_time, header.log_time)
                    }
                    _ => {}
                }
            }
        }
        for (id, (n, first, last)) in counts {
            let Some(c) = self.channels.get_mut(&id) else {
                return Err(self.corrupt(0, format!("messages on unknown channel {id}")));
            };
            let c = Arc::make_mut(c);
            c.message_count = n;
            c.first_ns = first;
            c.last_ns = last;
        }
        Ok(())
    }

    /// Reads and CRC-checks every chunk; the first damaged one is reported as
    /// [`EpisodeError::Corrupt`] with its offset.
    pub fn verify(&self) -> Result<(), EpisodeError> {
        for chunk in &self.chunks {
            self.chunk_records(chunk)?;
        }
        Ok(())
    }

    /// The records of one chunk, decompressed and CRC-checked.
    fn chunk_records(&self, chunk: &ChunkEntry) -> Result<Vec<Record<'static>>, EpisodeError> {
        let body = self.read_at(
            chunk.body.start,
            (chunk.body.end - chunk.body.start) as usize,
        )?;
        chunk_records(&body).map_err(|e| self.corrupt(chunk.offset, e))
    }

    /// The messages of one chunk in file order.
    fn decode_chunk(&self, chunk: &ChunkEntry) -> Result<Vec<RawMessage>, EpisodeError> {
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

    fn corrupt(&self, offset: u64, message: String) -> EpisodeError {
        EpisodeError::Corrupt {
            path: self.path.clone(),
            offset,
            message,
        }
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

/// Messages in log-time order: a k-way merge over the chunks, opening a chunk only once the
/// merge reaches its start time.
pub struct Messages<'r> {
    reader: &'r EpisodeReader,
    /// Chunks not opened yet, by start time.
    order: VecDeque<usize>,
    /// Messages of opened chunks, each sorted by log time.
    open: Vec<VecDeque<RawMessage>>,
    /// (log time, chunk order, index into `open`) of each open chunk's next message.
    heap: BinaryHeap<Reverse<(u64, usize)>>,
    start_ns: u64,
    failed: bool,
}

impl Messages<'_> {
    fn open_next_chunk(&mut self) -> Result<(), EpisodeError> {
        let Some(i) = self.order.pop_front() else {
            return Ok(());
        };
        let mut msgs = self.reader.decode_chunk(&self.reader.chunks[i])?;
        msgs.retain(|m| m.log_time >= self.start_ns);
        msgs.sort_by_key(|m| m.log_time); // stable: file order among equal times
        let slot = self.open.len();
        if let Some(first) = msgs.first() {
            self.heap.push(Reverse((first.log_time, slot)));
        }
        self.open.push(msgs.into());
        Ok(())
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RawMessage, EpisodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            // Open every chunk that may hold a message before the current earliest one.
            let next_start = self.order.front().map(|&i| self.reader.chunks[i].start_ns);
            let earliest = self.heap.peek().map(|Reverse((t, _))| *t);
            match (next_start, earliest) {
                (Some(s), Some(t)) if s > t => break,
                (None, _) => break,
                _ => {
                    if let Err(e) = self.open_next_chunk() {
                        self.failed = true;
                        return Some(Err(e));
                    }
                }
            }
        }
        let Reverse((_, slot)) = self.heap.pop()?;
        let msg = self.open[slot].pop_front()?;
        if let Some(next) = self.open[slot].front() {
            self.heap.push(Reverse((next.log_time, slot)));
        }
        Some(Ok(msg))
    }
}
