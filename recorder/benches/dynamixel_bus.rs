//! Control-loop round trip over the emulated Dynamixel bus: one sync read of the nine
//! servos of an ALOHA2 follower (present current/velocity/position) plus one sync write of
//! the seven goal positions, through the real driver and a pseudo-terminal.
//!
//! The pty moves bytes at memory speed, not at 1 Mbps, and the emulator answers from a
//! thread: the figures measure the driver and emulator overhead. The line time a real
//! 1 Mbps bus adds is printed separately, computed from the packet sizes.
//!
//! Run: `cargo bench --profile dev -p geomvla-recorder --bench dynamixel_bus`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use geomvla_recorder::devices::dynamixel::control_table as ct;
use geomvla_recorder::devices::dynamixel::{
    DynamixelArm, EmulatedBus, EmulatorConfig, InstructionPacket, RigConfig, StatusError,
    StatusPacket, servos_for_arm,
};
use geomvla_recorder::station::arm::{Arm, JOINTS, START_POSE};

const RIG_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/rig/aloha2_right.toml"
);
const ITERATIONS: usize = 3000;

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn report(label: &str, mut samples: Vec<Duration>, total: Duration) {
    samples.sort();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!(
        "{label}: {:.0} Hz over {} iterations; latency p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        samples.len() as f64 / total.as_secs_f64(),
        samples.len(),
        us(percentile(&samples, 0.5)),
        us(percentile(&samples, 0.99)),
        us(*samples.last().unwrap()),
    );
}

fn main() {
    let rig = RigConfig::load(RIG_PATH).expect("rig config");
    let config = rig.follower;
    let mut pose = [0.0; JOINTS];
    pose[..6].copy_from_slice(&START_POSE);
    pose[6] = 1.0;
    let servos = servos_for_arm(&config, &pose);
    let (_emu, port) = EmulatedBus::start(servos, EmulatorConfig::default()).expect("pty");
    let mut arm = DynamixelArm::with_port(&config, port).expect("setup");
    arm.set_torque(true).expect("torque");

    // Warm-up.
    for _ in 0..100 {
        arm.read_state().unwrap();
    }

    let mut read_only = Vec::with_capacity(ITERATIONS);
    let start = Instant::now();
    for _ in 0..ITERATIONS {
        let t = Instant::now();
        arm.read_state().unwrap();
        read_only.push(t.elapsed());
    }
    report("sync read, 9 servos", read_only, start.elapsed());

    let mut round_trip = Vec::with_capacity(ITERATIONS);
    let start = Instant::now();
    for k in 0..ITERATIONS {
        let t = Instant::now();
        let state = arm.read_state().unwrap();
        let mut target = state.position;
        target[0] = 0.2 * (k as f64 * 0.01).sin();
        arm.command(&target).unwrap();
        round_trip.push(t.elapsed());
    }
    report(
        "sync read 9 + sync write 7 goals",
        round_trip,
        start.elapsed(),
    );
    let stats = arm.bus_mut().stats();
    println!(
        "bus: {} transactions, {} retries, {} corrupt frames",
        stats.transactions, stats.retries, stats.corrupt_frames
    );

    // Bytes a real bus carries per loop iteration, and their time at 1 Mbps (10 bits/byte).
    let ids = config.servo_ids();
    let read = InstructionPacket::sync_read(ct::PRESENT_BLOCK_ADDRESS, ct::PRESENT_BLOCK_LEN, &ids)
        .encode()
        .len();
    let reply = StatusPacket {
        id: 1,
        error: StatusError::default(),
        params: vec![0; ct::PRESENT_BLOCK_LEN as usize],
    }
    .encode()
    .len();
    let goal = [0u8; 4];
    let entries: Vec<(u8, &[u8])> = config.joints.iter().map(|j| (j.id, &goal[..])).collect();
    let write = InstructionPacket::sync_write(ct::GOAL_POSITION.address, 4, &entries)
        .encode()
        .len();
    let bytes = read + ids.len() * reply + write;
    let line_ms = bytes as f64 * 10.0 / 1e6 * 1e3;
    println!(
        "1 Mbps line (computed, not measured): {read} + {}×{reply} + {write} = {bytes} bytes \
         = {line_ms:.2} ms per iteration (≤ {:.0} Hz before USB latency and return delays)",
        ids.len(),
        1e3 / line_ms
    );
}
