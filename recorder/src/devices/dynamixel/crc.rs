//! CRC-16 of Dynamixel Protocol 2.0 (polynomial 0x8005, initial value 0, no reflection,
//! no final xor — the CRC-16/BUYPASS variant the ROBOTIS manual tabulates).

/// The generator polynomial of the Protocol 2.0 checksum.
pub const CRC_POLY: u16 = 0x8005;

/// Lookup table: CRC of each byte value shifted into the top of a zero register.
const TABLE: [u16; 256] = build_table();

const fn build_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut byte = 0;
    while byte < 256 {
        let mut reg = (byte as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            reg = if reg & 0x8000 != 0 {
                (reg << 1) ^ CRC_POLY
            } else {
                reg << 1
            };
            bit += 1;
        }
        table[byte] = reg;
        byte += 1;
    }
    table
}

/// Continues a CRC over `data` from the running value `crc` (start from 0).
pub fn crc16_update(crc: u16, data: &[u8]) -> u16 {
    data.iter().fold(crc, |reg, &b| {
        let index = ((reg >> 8) as u8 ^ b) as usize;
        (reg << 8) ^ TABLE[index]
    })
}

/// CRC of a whole buffer: header, id, length, instruction and (stuffed) parameters.
pub fn crc16(data: &[u8]) -> u16 {
    crc16_update(0, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-by-bit reference of the same polynomial, independent of the table.
    fn crc_bitwise(data: &[u8]) -> u16 {
        let mut reg: u16 = 0;
        for &b in data {
            reg ^= (b as u16) << 8;
            for _ in 0..8 {
                reg = if reg & 0x8000 != 0 {
                    (reg << 1) ^ CRC_POLY
                } else {
                    reg << 1
                };
            }
        }
        reg
    }

    #[test]
    fn table_matches_bitwise_reference() {
        let data: Vec<u8> = (0..=255u8).chain((0..=255u8).rev()).collect();
        assert_eq!(crc16(&data), crc_bitwise(&data));
        // CRC-16/BUYPASS check value of "123456789".
        assert_eq!(crc16(b"123456789"), 0xFEE8);
    }

    #[test]
    fn incremental_equals_one_shot() {
        let data = b"FF FF FD 00 dynamixel";
        let (a, b) = data.split_at(7);
        assert_eq!(crc16_update(crc16(a), b), crc16(data));
    }
}
