//! Finding the next intact record after a damaged one, for recovery: MCAP records start with
//! an opcode and an 8-byte length, so the next offset where a data-section record of plausible
//! shape begins (its length prefixes fit, and another record or the end of the file follows
//! it) is where reading can go on.

use mcap::records::op;

use super::error::EpisodeError;
use super::record_bounds::check_lengths;

/// Records of an episode's data section after its first chunk.
const DATA_OPCODES: [u8; 4] = [op::CHUNK, op::MESSAGE_INDEX, op::METADATA, op::DATA_END];
/// Bytes scanned per read.
const WINDOW: u64 = 1 << 20;

/// Reads `len` bytes at an offset of the file.
pub(super) type ReadAt<'a> = &'a dyn Fn(u64, usize) -> Result<Vec<u8>, EpisodeError>;

/// Whether a record with `opcode` and body length `rec_len` at `pos` looks intact in a file of
/// `len` bytes.
fn plausible(read_at: ReadAt, len: u64, pos: u64, opcode: u8, rec_len: u64) -> bool {
    let end = pos + 9 + rec_len;
    let Ok(body) = read_at(pos + 9, rec_len as usize) else {
        return false;
    };
    if check_lengths(opcode, &body).is_err() {
        return false;
    }
    if end == len {
        return true;
    }
    if end + 9 > len {
        // Only the closing magic (8 bytes) may follow the last record.
        return len - end == 8;
    }
    let Ok(next) = read_at(end, 9) else {
        return false;
    };
    let next_len = u64::from_le_bytes(next[1..9].try_into().expect("8 bytes"));
    (0x01..=0x11).contains(&next[0]) && next_len <= len - end - 9
}

/// The offset of the first plausible data-section record at or after `from`, `None` if there
/// is none before the end of the file.
pub(super) fn next_record(
    read_at: ReadAt,
    len: u64,
    from: u64,
) -> Result<Option<u64>, EpisodeError> {
    let mut base = from;
    while base + 9 <= len {
        let n = (WINDOW + 8).min(len - base) as usize;
        let buf = read_at(base, n)?;
        for i in 0..buf.len().saturating_sub(8) {
            let opcode = buf[i];
            if !DATA_OPCODES.contains(&opcode) {
                continue;
            }
            let rec_len = u64::from_le_bytes(buf[i + 1..i + 9].try_into().expect("8 bytes"));
            let pos = base + i as u64;
            if rec_len <= len - pos - 9 && plausible(read_at, len, pos, opcode, rec_len) {
                return Ok(Some(pos));
            }
        }
        base += WINDOW;
    }
    Ok(None)
}
