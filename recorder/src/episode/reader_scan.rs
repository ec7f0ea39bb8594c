//! How [`EpisodeReader::open`] reads a file: the walk over its top-level records (chunks located,
//! schemas, channels, metadata and attachments parsed, damage skipped when salvaging) and the
//! per-channel message counts, from the message indexes where they can be trusted.

use std::collections::BTreeMap;
use std::sync::Arc;

use mcap::records::{Record, op};

use super::error::EpisodeError;
use super::mcap_file::EpisodeAttachment;
use super::raw_message::ChannelInfo;
use super::reader_chunks::{ChunkEntry, EpisodeReader, MAGIC};
use super::record_bounds::check_lengths;
use super::resync;

impl EpisodeReader {
    /// Walks the top-level records: chunks are located (only their time range is read),
    /// schemas, channels, metadata and attachments are parsed, index records skipped.
    pub(super) fn scan(&mut self) -> Result<(), EpisodeError> {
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
    pub(super) fn count_messages(&mut self) -> Result<(), EpisodeError> {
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
}
