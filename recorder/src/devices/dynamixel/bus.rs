//! The Dynamixel bus driver: one serial port (a U2D2 on the robot, a pseudo-terminal in the
//! emulator), request/reply transactions with a timeout and a bounded number of retries.

use std::path::Path;
use std::time::{Duration, Instant};

use serial2::SerialPort;

use super::control_table::Field;
use super::error::DxlError;
use super::packet::{
    BROADCAST_ID, Decoder, ErrorCode, Instruction, InstructionPacket, MAX_ID, StatusPacket,
};

/// Timeout and retry policy of a bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusConfig {
    /// How long one attempt waits for all its replies.
    pub timeout: Duration,
    /// Extra attempts after the first fails (timeout, corrupt reply, servo-side CRC error).
    pub retries: u32,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            timeout: Duration::from_millis(20),
            retries: 3,
        }
    }
}

/// Counters of a bus since it was opened.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Transactions started.
    pub transactions: u64,
    /// Attempts repeated after a failure.
    pub retries: u64,
    /// Packets dropped for a bad CRC or length.
    pub corrupt_frames: u64,
}

/// Reply to a ping.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PingReply {
    pub id: u8,
    /// Model number (XM430-W350: 1020, XM540-W270: 1120).
    pub model_number: u16,
    pub firmware_version: u8,
}

/// A Protocol 2.0 bus on one serial port.
pub struct Bus {
    port: SerialPort,
    name: String,
    config: BusConfig,
    decoder: Decoder,
    /// IDs whose last status packet had the hardware-alert bit set.
    alerts: Vec<u8>,
    stats: BusStats,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("name", &self.name)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Bus {
    /// Opens a serial device (raw 8N1 at `baud`; ALOHA2: 1 000 000). On Linux set the FTDI
    /// latency timer of a U2D2 to 1 ms (`/sys/bus/usb-serial/devices/ttyUSB*/latency_timer`)
    /// or every transaction waits 16 ms.
    pub fn open(path: impl AsRef<Path>, baud: u32, config: BusConfig) -> Result<Self, DxlError> {
        let name = path.as_ref().display().to_string();
        let port = SerialPort::open(path.as_ref(), baud).map_err(|source| DxlError::Io {
            port: name.clone(),
            source,
        })?;
        Ok(Self::from_port(port, name, config))
    }

    /// Uses an already opened port (e.g. the driver end of [`super::EmulatedBus`]); `name`
    /// appears in error messages.
    pub fn from_port(port: SerialPort, name: impl Into<String>, config: BusConfig) -> Self {
        Self {
            port,
            name: name.into(),
            config,
            decoder: Decoder::new(),
            alerts: Vec::new(),
            stats: BusStats::default(),
        }
    }

    /// Port name used in errors.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Timeout and retry policy.
    pub fn config(&self) -> BusConfig {
        self.config
    }

    /// Counters since the bus was opened.
    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// IDs whose reply in the last transaction carried the hardware-alert bit (read
    /// Hardware Error Status of these; the servo has switched its torque off).
    pub fn alerts(&self) -> &[u8] {
        &self.alerts
    }

    /// Pings one servo.
    pub fn ping(&mut self, id: u8) -> Result<PingReply, DxlError> {
        check_id(id)?;
        let reply = self.transact(&InstructionPacket::ping(id), &[id])?;
        let p = &reply[0].params;
        if p.len() != 3 {
            return Err(self.malformed(id, Instruction::Ping, p.len(), 3));
        }
        Ok(PingReply {
            id,
            model_number: u16::from_le_bytes([p[0], p[1]]),
            firmware_version: p[2],
        })
    }

    /// Reads `len` bytes at `address` of one servo.
    pub fn read(&mut self, id: u8, address: u16, len: u16) -> Result<Vec<u8>, DxlError> {
        check_id(id)?;
        let mut reply = self.transact(&InstructionPacket::read(id, address, len), &[id])?;
        let data = std::mem::take(&mut reply[0].params);
        if data.len() != len as usize {
            return Err(self.malformed(id, Instruction::Read, data.len(), len as usize));
        }
        Ok(data)
    }

    /// Reads a field as an unsigned little-endian integer.
    pub fn read_field(&mut self, id: u8, field: Field) -> Result<u32, DxlError> {
        let data = self.read(id, field.address, field.size)?;
        Ok(le_to_u32(&data))
    }

    /// Writes bytes at `address` of one servo and waits for its acknowledgement; to
    /// [`BROADCAST_ID`] the write is sent without waiting.
    pub fn write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<(), DxlError> {
        if id != BROADCAST_ID {
            check_id(id)?;
        }
        let expect: &[u8] = if id == BROADCAST_ID { &[] } else { &[id] };
        self.transact(&InstructionPacket::write(id, address, data), expect)?;
        Ok(())
    }

    /// Writes a field (its size taken from the table) as a little-endian integer.
    pub fn write_field(&mut self, id: u8, field: Field, value: u32) -> Result<(), DxlError> {
        let bytes = value.to_le_bytes();
        self.write(id, field.address, &bytes[..field.size as usize])
    }

    /// Reboots one servo (clears a hardware error; torque comes back off).
    pub fn reboot(&mut self, id: u8) -> Result<(), DxlError> {
        check_id(id)?;
        self.transact(&InstructionPacket::reboot(id), &[id])?;
        Ok(())
    }

    /// Reads `len` bytes at `address` of every servo in `ids` in one transaction; the
    /// result is in `ids` order.
    pub fn sync_read(
        &mut self,
        ids: &[u8],
        address: u16,
        len: u16,
    ) -> Result<Vec<Vec<u8>>, DxlError> {
        if ids.is_empty() {
            return Err(DxlError::InvalidRequest("sync read of no servos".into()));
        }
        for (i, &id) in ids.iter().enumerate() {
            check_id(id)?;
            if ids[..i].contains(&id) {
                return Err(DxlError::InvalidRequest(format!(
                    "servo id {id} appears twice in a sync read"
                )));
            }
        }
        let replies = self.transact(&InstructionPacket::sync_read(address, len, ids), ids)?;
        let mut out = Vec::with_capacity(ids.len());
        for (id, reply) in ids.iter().zip(replies) {
            if reply.params.len() != len as usize {
                return Err(self.malformed(
                    *id,
                    Instruction::SyncRead,
                    reply.params.len(),
                    len as usize,
                ));
            }
            out.push(reply.params);
        }
        Ok(out)
    }

    /// Reads a different block of each servo in one transaction: entries are
    /// (id, address, len); the result is in entry order.
    pub fn bulk_read(&mut self, entries: &[(u8, u16, u16)]) -> Result<Vec<Vec<u8>>, DxlError> {
        if entries.is_empty() {
            return Err(DxlError::InvalidRequest("bulk read of no servos".into()));
        }
        let mut ids = Vec::with_capacity(entries.len());
        for &(id, _, _) in entries {
            check_id(id)?;
            if ids.contains(&id) {
                return Err(DxlError::InvalidRequest(format!(
                    "servo id {id} appears twice in a bulk read"
                )));
            }
            ids.push(id);
        }
        let replies = self.transact(&InstructionPacket::bulk_read(entries), &ids)?;
        let mut out = Vec::with_capacity(entries.len());
        for (&(id, _, len), reply) in entries.iter().zip(replies) {
            if reply.params.len() != len as usize {
                return Err(self.malformed(
                    id,
                    Instruction::BulkRead,
                    reply.params.len(),
                    len as usize,
                ));
            }
            out.push(reply.params);
        }
        Ok(out)
    }

    /// Writes one field of many servos in one packet (no reply; servos with a matching
    /// Secondary ID execute it too). Each value is written as `field.size` bytes.
    pub fn sync_write_field(&mut self, field: Field, values: &[(u8, u32)]) -> Result<(), DxlError> {
        if values.is_empty() {
            return Err(DxlError::InvalidRequest("sync write to no servos".into()));
        }
        let size = field.size as usize;
        let bytes: Vec<(u8, [u8; 4])> = values
            .iter()
            .map(|&(id, v)| check_id(id).map(|_| (id, v.to_le_bytes())))
            .collect::<Result<_, _>>()?;
        let entries: Vec<(u8, &[u8])> = bytes.iter().map(|(id, b)| (*id, &b[..size])).collect();
        let packet = InstructionPacket::sync_write(field.address, field.size, &entries);
        self.transact(&packet, &[])?;
        Ok(())
    }

    /// Sends `request` and collects one status packet from each of `expect` (in that
    /// order), retrying the whole transaction on timeouts and corrupt replies.
    pub fn transact(
        &mut self,
        request: &InstructionPacket,
        expect: &[u8],
    ) -> Result<Vec<StatusPacket>, DxlError> {
        self.stats.transactions += 1;
        self.alerts.clear();
        let bytes = request.encode();
        let attempts = self.config.retries + 1;
        let mut detail = String::new();
        let mut missing = Vec::new();
        for attempt in 0..attempts {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            // Stale bytes of an earlier attempt must not be taken for this one's replies.
            let _ = self.port.discard_input_buffer();
            self.decoder.clear();
            self.port.write_all(&bytes).map_err(|source| DxlError::Io {
                port: self.name.clone(),
                source,
            })?;
            if expect.is_empty() {
                return Ok(Vec::new());
            }
            let mut replies: Vec<Option<StatusPacket>> = vec![None; expect.len()];
            let outcome = self.collect(expect, &mut replies)?;
            if replies.iter().all(Option::is_some) {
                let replies: Vec<StatusPacket> = replies.into_iter().flatten().collect();
                match replies.iter().find(|r| r.error.code.is_some()) {
                    Some(r) if r.error.code == Some(ErrorCode::CrcError) => {
                        detail = format!("servo id {} received a corrupt request", r.id);
                        missing = vec![r.id];
                        continue;
                    }
                    Some(r) => {
                        return Err(DxlError::Status {
                            port: self.name.clone(),
                            id: r.id,
                            instruction: request.instruction,
                            code: r.error.code.expect("checked above"),
                        });
                    }
                    None => {}
                }
                self.alerts = replies
                    .iter()
                    .filter(|r| r.error.alert)
                    .map(|r| r.id)
                    .collect();
                return Ok(replies);
            }
            missing = expect
                .iter()
                .zip(&replies)
                .filter(|(_, r)| r.is_none())
                .map(|(id, _)| *id)
                .collect();
            detail = outcome;
        }
        Err(DxlError::NoReply {
            port: self.name.clone(),
            instruction: request.instruction,
            missing,
            attempts,
            detail,
        })
    }

    /// Reads until every expected reply is in, as many packets as expected have arrived
    /// (some corrupt), or the timeout passes. Returns a description of the last problem.
    fn collect(
        &mut self,
        expect: &[u8],
        replies: &mut [Option<StatusPacket>],
    ) -> Result<String, DxlError> {
        let deadline = Instant::now() + self.config.timeout;
        let mut buf = [0u8; 512];
        let mut seen = 0usize;
        let mut problem = format!("timed out after {:?}", self.config.timeout);
        loop {
            while let Some(frame) = self.decoder.next_frame() {
                seen += 1;
                match frame {
                    Ok(frame) => {
                        let Some(status) = frame.into_status() else {
                            // An echo of our own request on a half-duplex adapter.
                            seen -= 1;
                            continue;
                        };
                        match expect.iter().position(|&id| id == status.id) {
                            Some(i) if replies[i].is_none() => replies[i] = Some(status),
                            _ => seen -= 1,
                        }
                    }
                    Err(e) => {
                        self.stats.corrupt_frames += 1;
                        problem = e.to_string();
                    }
                }
            }
            if replies.iter().all(Option::is_some) || seen >= expect.len() {
                return Ok(problem);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(problem);
            }
            let _ = self.port.set_read_timeout(deadline - now);
            match self.port.read(&mut buf) {
                Ok(0) => {}
                Ok(n) => self.decoder.push(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(source) => {
                    return Err(DxlError::Io {
                        port: self.name.clone(),
                        source,
                    });
                }
            }
        }
    }

    fn malformed(&self, id: u8, instruction: Instruction, got: usize, want: usize) -> DxlError {
        DxlError::Malformed {
            port: self.name.clone(),
            id,
            instruction,
            detail: format!("{got} data bytes, expected {want}"),
        }
    }
}

fn check_id(id: u8) -> Result<(), DxlError> {
    if id > MAX_ID {
        Err(DxlError::InvalidRequest(format!(
            "servo id {id} is outside 0..={MAX_ID}"
        )))
    } else {
        Ok(())
    }
}

/// Little-endian bytes (up to 4) as an unsigned integer.
pub fn le_to_u32(data: &[u8]) -> u32 {
    data.iter()
        .take(4)
        .enumerate()
        .fold(0, |acc, (i, &b)| acc | (u32::from(b) << (8 * i)))
}
