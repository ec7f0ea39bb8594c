//! An emulated Dynamixel bus: X-series servos with a real control table, served from a
//! thread behind a pseudo-terminal and speaking the same packet code as the driver, so the
//! real [`Bus`](super::Bus) and [`DynamixelArm`](super::DynamixelArm) run against it
//! unchanged. Faults can be injected per servo (corrupt replies, a dead servo) and for the
//! whole bus (reply latency).
//!
//! Behaviour modelled after the ROBOTIS e-manual: EEPROM fields (< 64) refuse writes while
//! torque is on (access error), read-only fields refuse writes, partial writes of a
//! multi-byte field give a data length error, goal positions outside the position limits a
//! data limit error; a servo also executes packets addressed to its Secondary ID without
//! replying; enabling torque sets Goal Position to Present Position. Motion is a simple
//! model: with torque on, Present Position moves toward Goal Position at a constant speed
//! (the Profile Velocity when set, else the emulator's speed); Present Current is a
//! proportional-to-error stand-in capped at the Current Limit — not a motor model.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serial2::SerialPort;

use super::control_table as ct;
pub use super::emulated_servo::{EmulatedServo, ServoFaults};
use super::packet::{
    BROADCAST_ID, Decoder, ErrorCode, Frame, Instruction, STATUS_INSTRUCTION, StatusPacket,
};

/// Model number of an XM430-W350 (ViperX forearm/wrist/gripper servos).
pub const XM430_W350: u16 = 1020;
/// Model number of an XM540-W270 (ViperX waist/shoulder/elbow servos).
pub const XM540_W270: u16 = 1120;

/// Bus-wide emulator settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatorConfig {
    /// Speed (ticks/s) at which a torqued servo moves toward its goal when its Profile
    /// Velocity is 0.
    pub speed_ticks_per_s: f64,
    /// Delay before each reply is written.
    pub latency: Duration,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            speed_ticks_per_s: 2000.0,
            latency: Duration::ZERO,
        }
    }
}

struct State {
    servos: Vec<EmulatedServo>,
    config: EmulatorConfig,
    last_step: Instant,
    packets: u64,
}

impl State {
    fn step(&mut self) {
        let now = Instant::now();
        let dt = (now - self.last_step).as_secs_f64();
        self.last_step = now;
        let speed = self.config.speed_ticks_per_s;
        for s in &mut self.servos {
            s.step(dt, speed);
        }
    }
}

/// A running emulated bus; dropping it stops the serving thread.
pub struct EmulatedBus {
    state: Arc<Mutex<State>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for EmulatedBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedBus").finish_non_exhaustive()
    }
}

impl EmulatedBus {
    /// Starts serving `servos` on a new pseudo-terminal pair; returns the bus and the
    /// driver's end of the line (give it to [`Bus::from_port`](super::Bus::from_port)).
    pub fn start(
        servos: Vec<EmulatedServo>,
        config: EmulatorConfig,
    ) -> std::io::Result<(Self, SerialPort)> {
        let (mut emulator_end, driver_end) = SerialPort::pair()?;
        emulator_end.set_read_timeout(Duration::from_millis(5))?;
        let state = Arc::new(Mutex::new(State {
            servos,
            config,
            last_step: Instant::now(),
            packets: 0,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (state, stop) = (Arc::clone(&state), Arc::clone(&stop));
            std::thread::Builder::new()
                .name("dynamixel-emulator".into())
                .spawn(move || serve(emulator_end, &state, &stop))?
        };
        Ok((
            Self {
                state,
                stop,
                thread: Some(thread),
            },
            driver_end,
        ))
    }

    /// Runs `f` on the servo with primary ID `id` (with its motion brought up to date);
    /// `None` if there is no such servo.
    pub fn with_servo<R>(&self, id: u8, f: impl FnOnce(&mut EmulatedServo) -> R) -> Option<R> {
        let mut state = self.lock();
        state.step();
        state.servos.iter_mut().find(|s| s.id() == id).map(f)
    }

    /// A snapshot of the servo with ID `id`.
    pub fn servo(&self, id: u8) -> Option<EmulatedServo> {
        self.with_servo(id, |s| s.clone())
    }

    /// Sets the injected faults of servo `id`; false if there is no such servo.
    pub fn set_faults(&self, id: u8, faults: ServoFaults) -> bool {
        self.with_servo(id, |s| s.faults = faults).is_some()
    }

    /// Changes the reply latency.
    pub fn set_latency(&self, latency: Duration) {
        self.lock().config.latency = latency;
    }

    /// Instruction packets received so far (any ID).
    pub fn packets_received(&self) -> u64 {
        self.lock().packets
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic in the serving thread must not hide the servos from the test.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Drop for EmulatedBus {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve(port: SerialPort, state: &Mutex<State>, stop: &AtomicBool) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 1024];
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(n) if n > 0 => decoder.push(&buf[..n]),
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            // The driver end was closed and reopened or is gone: keep serving until stopped.
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
        let mut frames = Vec::new();
        while let Some(f) = decoder.next_frame() {
            // Corrupt requests are dropped, as a servo does for a packet with a bad CRC
            // that it cannot attribute (the driver's timeout then retries).
            if let Ok(f) = f {
                frames.push(f);
            }
        }
        let mut out = Vec::new();
        let latency;
        {
            let mut st = state.lock().unwrap_or_else(|p| p.into_inner());
            st.step();
            for frame in frames {
                if frame.instruction == STATUS_INSTRUCTION {
                    continue;
                }
                st.packets += 1;
                handle(&mut st.servos, &frame, &mut out);
            }
            latency = st.config.latency;
        }
        if !out.is_empty() {
            if !latency.is_zero() {
                std::thread::sleep(latency);
            }
            let _ = port.write_all(&out);
        }
    }
}

/// Executes one instruction packet on the servos and appends the replies' bytes to `out`.
fn handle(servos: &mut [EmulatedServo], frame: &Frame, out: &mut Vec<u8>) {
    let p = &frame.payload;
    let reply = |s: &mut EmulatedServo, status: StatusPacket, out: &mut Vec<u8>| {
        let mut bytes = status.encode();
        if s.faults.corrupt_replies > 0 {
            let last = bytes.len() - 1;
            bytes[last] ^= 0x5A;
            if s.faults.corrupt_replies != u32::MAX {
                s.faults.corrupt_replies -= 1;
            }
        }
        out.extend_from_slice(&bytes);
    };
    let instruction = Instruction::from_code(frame.instruction);
    match instruction {
        Some(Instruction::SyncRead) | Some(Instruction::BulkRead) => {
            let entries: Vec<(u8, u16, u16)> = if instruction == Some(Instruction::SyncRead) {
                if p.len() < 4 {
                    return;
                }
                let (a, n) = (
                    u16::from_le_bytes([p[0], p[1]]),
                    u16::from_le_bytes([p[2], p[3]]),
                );
                p[4..].iter().map(|&id| (id, a, n)).collect()
            } else {
                p.chunks_exact(5)
                    .map(|c| {
                        (
                            c[0],
                            u16::from_le_bytes([c[1], c[2]]),
                            u16::from_le_bytes([c[3], c[4]]),
                        )
                    })
                    .collect()
            };
            for (id, a, n) in entries {
                if let Some(s) = servos.iter_mut().find(|s| s.id() == id && !s.faults.silent) {
                    let status = match s.read(a, n) {
                        Ok(data) => s.status(None, data),
                        Err(code) => s.status(Some(code), Vec::new()),
                    };
                    reply(s, status, out);
                }
            }
        }
        Some(Instruction::SyncWrite) => {
            if p.len() < 4 {
                return;
            }
            let a = u16::from_le_bytes([p[0], p[1]]);
            let n = u16::from_le_bytes([p[2], p[3]]) as usize;
            let entries: Vec<&[u8]> = p[4..].chunks_exact(n + 1).collect();
            for s in servos.iter_mut().filter(|s| !s.faults.silent) {
                let own = entries.iter().find(|e| e[0] == s.id());
                let shadow = entries.iter().find(|e| e[0] == s.secondary_id());
                if let Some(e) = own.or(shadow) {
                    s.last_refusal = s.write(a, &e[1..]).err();
                }
            }
        }
        _ => {
            for s in servos.iter_mut().filter(|s| !s.faults.silent) {
                let primary = frame.id == s.id();
                let addressed = primary || frame.id == BROADCAST_ID || frame.id == s.secondary_id();
                if !addressed {
                    continue;
                }
                let status = match instruction {
                    Some(Instruction::Ping) => {
                        let mut d = (s.get(ct::MODEL_NUMBER) as u16).to_le_bytes().to_vec();
                        d.push(s.get(ct::FIRMWARE_VERSION) as u8);
                        let ok = s.status(None, d);
                        // Broadcast ping is answered by every servo.
                        if primary || frame.id == BROADCAST_ID {
                            reply(s, ok, out);
                        }
                        continue;
                    }
                    Some(Instruction::Read) if p.len() == 4 => {
                        let (a, n) = (
                            u16::from_le_bytes([p[0], p[1]]),
                            u16::from_le_bytes([p[2], p[3]]),
                        );
                        match s.read(a, n) {
                            Ok(d) => s.status(None, d),
                            Err(c) => s.status(Some(c), Vec::new()),
                        }
                    }
                    Some(Instruction::Write) if p.len() > 2 => {
                        let a = u16::from_le_bytes([p[0], p[1]]);
                        let result = s.write(a, &p[2..]);
                        s.last_refusal = result.err();
                        s.status(result.err(), Vec::new())
                    }
                    Some(Instruction::Reboot) => {
                        s.reboot();
                        s.status(None, Vec::new())
                    }
                    Some(Instruction::Read | Instruction::Write) => {
                        s.status(Some(ErrorCode::DataLength), Vec::new())
                    }
                    _ => s.status(Some(ErrorCode::InstructionError), Vec::new()),
                };
                // Only the primary ID replies; broadcast and shadow-addressed packets don't.
                if primary {
                    reply(s, status, out);
                }
            }
        }
    }
}

/// Servos of a whole arm as its rig config describes it (joints and shadows, factory
/// defaults otherwise), standing at the joint angles `pose` (clamped into the limits).
/// Waist, shoulder and elbow report an XM540-W270, the rest an XM430-W350 — only ping
/// replies depend on it.
pub fn servos_for_arm(
    arm: &super::rig::ArmConfig,
    pose: &[f64; crate::station::arm::JOINTS],
) -> Vec<EmulatedServo> {
    let mut servos = Vec::new();
    for (i, j) in arm.joints.iter().enumerate() {
        let model = if i < 3 { XM540_W270 } else { XM430_W350 };
        let ticks = j
            .calibration
            .radians_to_ticks(pose[i].clamp(j.lower, j.upper));
        servos.push(EmulatedServo::new(j.id, model, ticks));
        if let Some(shadow) = j.shadow_id {
            servos.push(EmulatedServo::new(shadow, model, ticks));
        }
    }
    servos
}
