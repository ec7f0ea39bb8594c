//! Messages in log-time order: [`EpisodeReader::messages`] and [`Messages`], a k-way merge over
//! the chunks that opens a chunk only once the merge reaches its start time.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

use super::error::EpisodeError;
use super::raw_message::RawMessage;
use super::reader_chunks::EpisodeReader;

impl EpisodeReader {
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
