//! Dynamixel Protocol 2.0 packets: framing, byte stuffing, CRC and a resynchronising decoder.
//!
//! Wire format (both directions): `FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS… | CRC_L CRC_H`
//! where LEN counts the bytes after itself (instruction, stuffed parameters, CRC) and the CRC
//! covers everything before it. A status packet is instruction `0x55` whose first parameter
//! is the error byte. Inside the parameters every `FF FF FD` is sent as `FF FF FD FD`, so the
//! header can never appear inside a packet and the decoder resynchronises on it.

use thiserror::Error;

use super::crc::crc16;

/// Packet header.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Broadcast ID: every servo executes the instruction; only ping and sync/bulk read reply.
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest ID a servo can have.
pub const MAX_ID: u8 = 252;
/// Largest LEN field the decoder accepts; longer ones are treated as line garbage. No packet
/// this driver exchanges comes close (a sync read of 253 servos is under 300 bytes).
pub const MAX_LENGTH_FIELD: usize = 1024;
/// Instruction code of status (reply) packets.
pub const STATUS_INSTRUCTION: u8 = 0x55;

/// Instructions this driver and the emulator speak.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Instruction {
    /// Is a servo there? Reply: model number (2 B) and firmware version (1 B).
    Ping,
    /// Read `len` bytes at `address` of one servo.
    Read,
    /// Write bytes at `address` of one servo (or broadcast).
    Write,
    /// Restart a servo (clears a hardware error).
    Reboot,
    /// Read the same field of many servos in one transaction; each replies in list order.
    SyncRead,
    /// Write the same field of many servos in one packet; no reply.
    SyncWrite,
    /// Read a different field of each listed servo.
    BulkRead,
}

impl Instruction {
    /// The instruction byte on the wire.
    pub fn code(self) -> u8 {
        match self {
            Instruction::Ping => 0x01,
            Instruction::Read => 0x02,
            Instruction::Write => 0x03,
            Instruction::Reboot => 0x08,
            Instruction::SyncRead => 0x82,
            Instruction::SyncWrite => 0x83,
            Instruction::BulkRead => 0x92,
        }
    }

    /// Parses an instruction byte; `None` for codes this driver does not implement.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0x01 => Instruction::Ping,
            0x02 => Instruction::Read,
            0x03 => Instruction::Write,
            0x08 => Instruction::Reboot,
            0x82 => Instruction::SyncRead,
            0x83 => Instruction::SyncWrite,
            0x92 => Instruction::BulkRead,
            _ => return None,
        })
    }
}

/// Error number in the low 7 bits of a status packet's error byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorCode {
    /// 0x01: the instruction failed.
    ResultFail,
    /// 0x02: undefined instruction, or action without reg write.
    InstructionError,
    /// 0x03: the servo received a packet with a bad CRC.
    CrcError,
    /// 0x04: the value is outside the field's range.
    DataRange,
    /// 0x05: fewer bytes than the field needs.
    DataLength,
    /// 0x06: the value exceeds a configured limit.
    DataLimit,
    /// 0x07: read-only/undefined address, or EEPROM written while torque is on.
    Access,
    /// Any other number.
    Other(u8),
}

impl ErrorCode {
    fn from_number(n: u8) -> Option<Self> {
        Some(match n {
            0 => return None,
            1 => ErrorCode::ResultFail,
            2 => ErrorCode::InstructionError,
            3 => ErrorCode::CrcError,
            4 => ErrorCode::DataRange,
            5 => ErrorCode::DataLength,
            6 => ErrorCode::DataLimit,
            7 => ErrorCode::Access,
            n => ErrorCode::Other(n),
        })
    }

    fn number(self) -> u8 {
        match self {
            ErrorCode::ResultFail => 1,
            ErrorCode::InstructionError => 2,
            ErrorCode::CrcError => 3,
            ErrorCode::DataRange => 4,
            ErrorCode::DataLength => 5,
            ErrorCode::DataLimit => 6,
            ErrorCode::Access => 7,
            ErrorCode::Other(n) => n & 0x7F,
        }
    }

    /// What the ROBOTIS manual says the error means.
    pub fn describe(self) -> &'static str {
        match self {
            ErrorCode::ResultFail => "result fail: the instruction could not be processed",
            ErrorCode::InstructionError => "instruction error: undefined instruction",
            ErrorCode::CrcError => "CRC error: the servo received a corrupt packet",
            ErrorCode::DataRange => "data range error: value outside the field's range",
            ErrorCode::DataLength => "data length error: write shorter than the field",
            ErrorCode::DataLimit => "data limit error: value beyond the configured limit",
            ErrorCode::Access => {
                "access error: read-only or undefined address, or EEPROM written with torque on"
            }
            ErrorCode::Other(_) => "unknown error number",
        }
    }
}

/// The error byte of a status packet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StatusError {
    /// Error number, `None` when the instruction succeeded.
    pub code: Option<ErrorCode>,
    /// Bit 7: the servo has a hardware error (see Hardware Error Status, address 70).
    pub alert: bool,
}

impl StatusError {
    /// Decodes the error byte.
    pub fn from_byte(b: u8) -> Self {
        StatusError {
            code: ErrorCode::from_number(b & 0x7F),
            alert: b & 0x80 != 0,
        }
    }

    /// Encodes the error byte.
    pub fn to_byte(self) -> u8 {
        self.code.map_or(0, ErrorCode::number) | if self.alert { 0x80 } else { 0 }
    }
}

/// Appends `data` to `out`, inserting `FD` after every `FF FF FD` (byte stuffing).
pub fn stuff_into(data: &[u8], out: &mut Vec<u8>) {
    let start = out.len();
    for &b in data {
        out.push(b);
        if out.len() - start >= 3 && out[out.len() - 3..] == [0xFF, 0xFF, 0xFD] {
            out.push(0xFD);
        }
    }
}

/// Byte-stuffed copy of `data`.
pub fn stuff(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + 4);
    stuff_into(data, &mut out);
    out
}

/// Removes stuffing: drops the `FD` following every `FF FF FD`.
pub fn unstuff(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len());
    let mut i = 0;
    while i < data.len() {
        out.push(data[i]);
        if i >= 2 && data[i - 2..=i] == [0xFF, 0xFF, 0xFD] && data.get(i + 1) == Some(&0xFD) {
            i += 1;
        }
        i += 1;
    }
    out
}

/// Builds a complete packet: header, id, length, instruction, stuffed payload, CRC.
pub fn encode_frame(id: u8, instruction: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(10 + payload.len() + payload.len() / 8);
    out.extend_from_slice(&HEADER);
    out.push(id);
    out.extend_from_slice(&[0, 0]);
    out.push(instruction);
    stuff_into(payload, &mut out);
    let length = (out.len() - 7 + 2) as u16;
    out[5..7].copy_from_slice(&length.to_le_bytes());
    let crc = crc16(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// One decoded packet of either direction, parameters already unstuffed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    pub id: u8,
    /// Instruction byte (`0x55` for status packets).
    pub instruction: u8,
    /// Parameters (for a status packet: error byte, then data).
    pub payload: Vec<u8>,
}

impl Frame {
    /// Interprets the frame as a status packet, `None` if it is an instruction packet or has
    /// no error byte.
    pub fn into_status(self) -> Option<StatusPacket> {
        if self.instruction != STATUS_INSTRUCTION || self.payload.is_empty() {
            return None;
        }
        let mut payload = self.payload;
        let error = StatusError::from_byte(payload.remove(0));
        Some(StatusPacket {
            id: self.id,
            error,
            params: payload,
        })
    }
}

/// An instruction packet (host → servo).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InstructionPacket {
    pub id: u8,
    pub instruction: Instruction,
    pub params: Vec<u8>,
}

impl InstructionPacket {
    /// Ping one servo (or broadcast).
    pub fn ping(id: u8) -> Self {
        Self::new(id, Instruction::Ping, Vec::new())
    }

    /// Read `len` bytes at `address`.
    pub fn read(id: u8, address: u16, len: u16) -> Self {
        let mut p = address.to_le_bytes().to_vec();
        p.extend_from_slice(&len.to_le_bytes());
        Self::new(id, Instruction::Read, p)
    }

    /// Write `data` at `address`.
    pub fn write(id: u8, address: u16, data: &[u8]) -> Self {
        let mut p = address.to_le_bytes().to_vec();
        p.extend_from_slice(data);
        Self::new(id, Instruction::Write, p)
    }

    /// Reboot one servo.
    pub fn reboot(id: u8) -> Self {
        Self::new(id, Instruction::Reboot, Vec::new())
    }

    /// Sync read of `len` bytes at `address` from each of `ids` (sent to broadcast).
    pub fn sync_read(address: u16, len: u16, ids: &[u8]) -> Self {
        let mut p = address.to_le_bytes().to_vec();
        p.extend_from_slice(&len.to_le_bytes());
        p.extend_from_slice(ids);
        Self::new(BROADCAST_ID, Instruction::SyncRead, p)
    }

    /// Sync write of `len` bytes at `address`: each entry is an id and exactly `len` bytes.
    pub fn sync_write(address: u16, len: u16, entries: &[(u8, &[u8])]) -> Self {
        let mut p = address.to_le_bytes().to_vec();
        p.extend_from_slice(&len.to_le_bytes());
        for (id, data) in entries {
            debug_assert_eq!(data.len(), len as usize);
            p.push(*id);
            p.extend_from_slice(data);
        }
        Self::new(BROADCAST_ID, Instruction::SyncWrite, p)
    }

    /// Bulk read: each entry is (id, address, len).
    pub fn bulk_read(entries: &[(u8, u16, u16)]) -> Self {
        let mut p = Vec::with_capacity(entries.len() * 5);
        for (id, address, len) in entries {
            p.push(*id);
            p.extend_from_slice(&address.to_le_bytes());
            p.extend_from_slice(&len.to_le_bytes());
        }
        Self::new(BROADCAST_ID, Instruction::BulkRead, p)
    }

    fn new(id: u8, instruction: Instruction, params: Vec<u8>) -> Self {
        Self {
            id,
            instruction,
            params,
        }
    }

    /// Wire bytes.
    pub fn encode(&self) -> Vec<u8> {
        encode_frame(self.id, self.instruction.code(), &self.params)
    }
}

/// A status packet (servo → host).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StatusPacket {
    pub id: u8,
    pub error: StatusError,
    /// Data returned (read data, ping model/firmware), unstuffed.
    pub params: Vec<u8>,
}

impl StatusPacket {
    /// Wire bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut payload = Vec::with_capacity(1 + self.params.len());
        payload.push(self.error.to_byte());
        payload.extend_from_slice(&self.params);
        encode_frame(self.id, STATUS_INSTRUCTION, &payload)
    }
}

/// Why bytes on the line did not form a packet.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum FrameError {
    /// The CRC did not match: the packet was corrupted on the line.
    #[error(
        "CRC mismatch in packet from id {id}: computed {computed:#06x}, received {received:#06x}"
    )]
    Crc {
        id: u8,
        computed: u16,
        received: u16,
    },
    /// The length field is impossible (shorter than a bare packet or absurdly long).
    #[error("impossible length field {length} in packet from id {id}")]
    Length { id: u8, length: usize },
}

/// Incremental decoder: feed it whatever the port returned; it yields packets, skipping
/// garbage, waiting on partial packets, and resynchronising after corrupt ones.
#[derive(Clone, Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
}

impl Decoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Drops everything buffered.
    pub fn clear(&mut self) {
        self.buf.clear();
    }

    /// Number of bytes buffered (not yet a complete packet).
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Next packet, an error for a corrupt one (already skipped), or `None` when more bytes
    /// are needed.
    pub fn next_frame(&mut self) -> Option<Result<Frame, FrameError>> {
        let start = self.buf.windows(4).position(|w| w == HEADER);
        match start {
            None => {
                // Keep a possible partial header at the end.
                let keep = self.buf.len().min(3);
                self.buf.drain(..self.buf.len() - keep);
                return None;
            }
            Some(start) => {
                self.buf.drain(..start);
            }
        }
        if self.buf.len() < 7 {
            return None;
        }
        let id = self.buf[4];
        let length = u16::from_le_bytes([self.buf[5], self.buf[6]]) as usize;
        if !(3..=MAX_LENGTH_FIELD).contains(&length) {
            self.buf.drain(..1);
            return Some(Err(FrameError::Length { id, length }));
        }
        let total = 7 + length;
        if self.buf.len() < total {
            return None;
        }
        let computed = crc16(&self.buf[..total - 2]);
        let received = u16::from_le_bytes([self.buf[total - 2], self.buf[total - 1]]);
        if computed != received {
            self.buf.drain(..1);
            return Some(Err(FrameError::Crc {
                id,
                computed,
                received,
            }));
        }
        let frame = Frame {
            id,
            instruction: self.buf[7],
            payload: unstuff(&self.buf[8..total - 2]),
        };
        self.buf.drain(..total);
        Some(Ok(frame))
    }
}
