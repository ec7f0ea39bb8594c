//! One MCAP chunk's records from its record body, with every size checked before anything is
//! allocated: the claimed uncompressed size against the compressed one, every length prefix
//! against the bytes that follow it, and every record the decompressor buffers against the
//! chunk's size. CRCs are checked.

use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::record_bounds::check_lengths;

/// The largest uncompressed size accepted for a chunk of `compressed` bytes: 1024 times it
/// plus 1 MiB (a recorded chunk mixes JPEG colour with depth, far below that ratio), and
/// never over 1 GiB.
pub(crate) fn max_uncompressed(compressed: u64) -> u64 {
    compressed
        .saturating_mul(1024)
        .saturating_add(1 << 20)
        .min(1 << 30)
}

/// The records of the chunk whose record body is `body`; the error says what is damaged.
pub(crate) fn chunk_records(body: &[u8]) -> Result<Vec<Record<'static>>, String> {
    check_lengths(op::CHUNK, body)?;
    let (header, compressed) = match mcap::parse_record(op::CHUNK, body) {
        Ok(Record::Chunk { header, data }) => (header, data),
        Ok(_) => unreachable!("parse_record(CHUNK) returns a chunk"),
        Err(e) => return Err(e.to_string()),
    };
    // The mcap crate allocates the header's uncompressed size before decompressing: a
    // damaged size field must not become a huge allocation.
    let bound = max_uncompressed(compressed.len() as u64);
    if header.uncompressed_size > bound {
        return Err(format!(
            "chunk claims {} uncompressed bytes from {} compressed (at most {bound} accepted): \
             a damaged size field",
            header.uncompressed_size,
            compressed.len()
        ));
    }
    // Through the sans-io reader, not `ChunkReader`: it bounds every record it buffers
    // (inner records included) by the chunk's validated size, so a damaged length field
    // inside the decompressed data cannot become a huge allocation either.
    let limit =
        usize::try_from(header.uncompressed_size.max(body.len() as u64 + 9)).unwrap_or(usize::MAX);
    drop(compressed);
    // The reader is fed the chunk record: its 9-byte head, then the body as it is.
    let mut head = [0u8; 9];
    head[0] = op::CHUNK;
    head[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
    let mut parts = [&head[..], body];
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| format!("chunk: {e}"))? {
            LinearReadEvent::ReadRequest(need) => {
                let mut n = 0;
                if let Some(input) = parts.iter_mut().find(|p| !p.is_empty()) {
                    n = need.min(input.len());
                    reader.insert(n).copy_from_slice(&input[..n]);
                    *input = &input[n..];
                }
                reader.notify_read(n);
            }
            LinearReadEvent::Record { data, opcode } => {
                // MCAP chunks hold only schemas, channels and messages; anything else is
                // damage (and would be parsed, and allocated, unchecked).
                if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                    return Err(format!(
                        "chunk: a record of kind {opcode:#04x}, which chunks never hold"
                    ));
                }
                check_lengths(opcode, data).map_err(|e| format!("chunk: {e}"))?;
                let r = mcap::parse_record(opcode, data).map_err(|e| format!("chunk: {e}"))?;
                out.push(r.into_owned());
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An uncompressed chunk record body holding `records` (opcode, body).
    fn chunk_body(records: &[(u8, Vec<u8>)]) -> Vec<u8> {
        let mut data = Vec::new();
        for (op, body) in records {
            data.push(*op);
            data.extend_from_slice(&(body.len() as u64).to_le_bytes());
            data.extend_from_slice(body);
        }
        let mut b = Vec::new();
        b.extend_from_slice(&0u64.to_le_bytes()); // start time
        b.extend_from_slice(&0u64.to_le_bytes()); // end time
        b.extend_from_slice(&(data.len() as u64).to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes()); // CRC 0: not checked
        b.extend_from_slice(&0u32.to_le_bytes()); // compression "" (stored as is)
        b.extend_from_slice(&(data.len() as u64).to_le_bytes());
        b.extend_from_slice(&data);
        b
    }

    /// What the long mutation run found: an attachment-index record inside a chunk, whose
    /// name length the mcap crate would allocate (2.2 GB) before failing. Chunks never hold
    /// one: refused before parsing.
    #[test]
    fn a_chunk_holding_a_record_chunks_never_hold_is_refused() {
        let message = (op::MESSAGE, vec![0u8; 22]);
        assert_eq!(
            chunk_records(&chunk_body(std::slice::from_ref(&message))).map(|r| r.len()),
            Ok(1)
        );
        let mut index = vec![0u8; 32];
        index.extend_from_slice(&2_256_823_811u32.to_le_bytes());
        let e = chunk_records(&chunk_body(&[message, (op::ATTACHMENT_INDEX, index)])).unwrap_err();
        assert!(e.contains("which chunks never hold"), "{e}");
    }
}
