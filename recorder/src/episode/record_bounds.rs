//! Length checks of MCAP record bodies before the `mcap` crate parses them: the crate
//! allocates every string, byte field and map by its length prefix, so a damaged prefix
//! would become an allocation of up to 4 GiB (or 2⁶⁴ bytes). Each prefix must fit in the
//! bytes that follow it.

use mcap::records::op;

/// One field of a record body.
#[derive(Clone, Copy)]
enum Field {
    Fixed(usize),
    /// `u32` length, then that many bytes.
    Str,
    /// `u32` length, then that many bytes.
    Bytes32,
    /// `u64` length, then that many bytes.
    Bytes64,
    /// `u32` byte length, then string → string pairs filling it.
    StrMap,
    /// `u32` byte length, then fixed-size entries of this many bytes filling it.
    Array(usize),
}

use Field::*;

/// The fields of the record kinds the episode reader parses; `None` for others (not parsed).
fn layout(opcode: u8) -> Option<&'static [Field]> {
    Some(match opcode {
        op::HEADER => &[Str, Str],
        op::FOOTER => &[Fixed(20)],
        op::SCHEMA => &[Fixed(2), Str, Str, Bytes32],
        op::CHANNEL => &[Fixed(4), Str, Str, StrMap],
        op::MESSAGE => &[Fixed(22)],
        // start, end, uncompressed size, CRC, compression, then the compressed bytes.
        op::CHUNK => &[Fixed(28), Str, Bytes64],
        op::MESSAGE_INDEX => &[Fixed(2), Array(16)],
        op::ATTACHMENT => &[Fixed(16), Str, Str, Bytes64, Fixed(4)],
        op::METADATA => &[Str, StrMap],
        _ => return None,
    })
}

/// Reads a little-endian length of `n` bytes at `*pos`, advancing it.
fn length(body: &[u8], pos: &mut usize, n: usize) -> Result<u64, String> {
    let bytes = body
        .get(*pos..*pos + n)
        .ok_or_else(|| format!("record ends inside a length field at byte {}", *pos))?;
    *pos += n;
    let mut v = [0u8; 8];
    v[..n].copy_from_slice(bytes);
    Ok(u64::from_le_bytes(v))
}

/// Skips `len` bytes at `*pos`, which must all be there.
fn skip(body: &[u8], pos: &mut usize, len: u64, what: &str) -> Result<(), String> {
    let left = (body.len() - *pos) as u64;
    if len > left {
        return Err(format!(
            "{what} of {len} bytes at byte {} runs past the record's end ({left} bytes left)",
            *pos
        ));
    }
    *pos += len as usize;
    Ok(())
}

/// Checks that every length prefix of a record body with `opcode` fits in the body.
pub fn check_lengths(opcode: u8, body: &[u8]) -> Result<(), String> {
    let Some(fields) = layout(opcode) else {
        return Ok(());
    };
    let mut pos = 0;
    for &f in fields {
        match f {
            Fixed(n) => skip(body, &mut pos, n as u64, "a fixed field")?,
            Str | Bytes32 => {
                let n = length(body, &mut pos, 4)?;
                skip(body, &mut pos, n, "a string or byte field")?;
            }
            Bytes64 => {
                let n = length(body, &mut pos, 8)?;
                skip(body, &mut pos, n, "a byte field")?;
            }
            StrMap => {
                let n = length(body, &mut pos, 4)?;
                let start = pos;
                skip(body, &mut pos, n, "a map")?;
                let map = &body[start..pos];
                let mut p = 0;
                while p < map.len() {
                    for _ in 0..2 {
                        let s = length(map, &mut p, 4)?;
                        skip(map, &mut p, s, "a map string")?;
                    }
                }
            }
            Array(entry) => {
                let n = length(body, &mut pos, 4)?;
                if n % entry as u64 != 0 {
                    return Err(format!(
                        "an array of {n} bytes is not whole {entry}-byte entries"
                    ));
                }
                skip(body, &mut pos, n, "an array")?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn length_prefixes_must_fit_the_record() {
        // A schema: id, name "a", encoding "b", data [1, 2].
        let mut schema = vec![7, 0];
        for s in [&b"a"[..], b"b"] {
            schema.extend_from_slice(&(s.len() as u32).to_le_bytes());
            schema.extend_from_slice(s);
        }
        schema.extend_from_slice(&2u32.to_le_bytes());
        schema.extend_from_slice(&[1, 2]);
        assert_eq!(check_lengths(op::SCHEMA, &schema), Ok(()));
        let mut bad = schema.clone();
        bad[2..6].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = check_lengths(op::SCHEMA, &bad).unwrap_err();
        assert!(
            e.contains("4294967295 bytes") && e.contains("past the record's end"),
            "{e}"
        );
        assert!(check_lengths(op::SCHEMA, &schema[..schema.len() - 1]).is_err());
        // A metadata map whose inner string claims more than the map holds.
        let mut meta = 0u32.to_le_bytes().to_vec();
        meta.extend_from_slice(&12u32.to_le_bytes());
        meta.extend_from_slice(&100u32.to_le_bytes());
        meta.extend_from_slice(&[0; 8]);
        assert!(
            check_lengths(op::METADATA, &meta)
                .unwrap_err()
                .contains("map string")
        );
    }
}
