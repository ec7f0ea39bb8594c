//! The bus driver over a pseudo-terminal against the emulated servos: transactions, retries,
//! faults and the control table's access rules.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use geomvla_recorder::devices::dynamixel::control_table as ct;
use geomvla_recorder::devices::dynamixel::emulator::XM540_W270;
use geomvla_recorder::devices::dynamixel::{
    Bus, BusConfig, Decoder, DxlError, EmulatedBus, EmulatedServo, EmulatorConfig, ErrorCode,
    Instruction, InstructionPacket, ServoFaults,
};

const CONFIG: BusConfig = BusConfig {
    timeout: Duration::from_millis(20),
    retries: 3,
};

/// Nine servos, ID k at position 1000 + 100·k.
fn nine() -> (EmulatedBus, Bus) {
    let servos = (1..=9)
        .map(|id| EmulatedServo::new(id, XM540_W270, 1000 + 100 * i32::from(id)))
        .collect();
    let (emu, port) = EmulatedBus::start(servos, EmulatorConfig::default()).unwrap();
    (emu, Bus::from_port(port, "emulated", CONFIG))
}

#[test]
fn ping_returns_model_and_firmware() {
    let (_emu, mut bus) = nine();
    let r = bus.ping(4).unwrap();
    assert_eq!(
        (r.id, r.model_number, r.firmware_version),
        (4, XM540_W270, 48)
    );
}

#[test]
fn sync_read_of_nine_servos_in_one_transaction() {
    let (emu, mut bus) = nine();
    let ids: Vec<u8> = (1..=9).collect();
    let before = emu.packets_received();
    let data = bus
        .sync_read(&ids, ct::PRESENT_POSITION.address, 4)
        .unwrap();
    assert_eq!(emu.packets_received() - before, 1);
    let positions: Vec<i32> = data
        .iter()
        .map(|d| i32::from_le_bytes(d[..].try_into().unwrap()))
        .collect();
    let expected: Vec<i32> = (1..=9).map(|k| 1000 + 100 * k).collect();
    assert_eq!(positions, expected);
    // Reply order follows the request, not the IDs.
    let data = bus
        .sync_read(&[9, 1], ct::PRESENT_POSITION.address, 4)
        .unwrap();
    assert_eq!(data[0], 1900i32.to_le_bytes());
    assert_eq!(data[1], 1100i32.to_le_bytes());
}

#[test]
fn bulk_read_reads_a_different_field_of_each_servo() {
    let (_emu, mut bus) = nine();
    let data = bus
        .bulk_read(&[
            (2, ct::PRESENT_POSITION.address, 4),
            (9, ct::OPERATING_MODE.address, 1),
            (5, ct::MODEL_NUMBER.address, 2),
        ])
        .unwrap();
    assert_eq!(data[0], 1200i32.to_le_bytes());
    assert_eq!(data[1], vec![3]);
    assert_eq!(data[2], XM540_W270.to_le_bytes());
}

#[test]
fn sync_write_then_read_back_and_servos_move() {
    let (emu, mut bus) = nine();
    let ids: Vec<u8> = (1..=9).collect();
    let goals: Vec<(u8, u32)> = ids.iter().map(|&id| (id, 2000 + u32::from(id))).collect();
    bus.sync_write_field(ct::GOAL_POSITION, &goals).unwrap();
    let back = bus.sync_read(&ids, ct::GOAL_POSITION.address, 4).unwrap();
    for ((_, g), d) in goals.iter().zip(&back) {
        assert_eq!(*d, g.to_le_bytes());
    }
    // Torque is off: nothing moves.
    assert_eq!(emu.servo(3).unwrap().present_position(), 1300);
    // Enabling torque holds the present position (goal := present).
    bus.write_field(3, ct::TORQUE_ENABLE, 1).unwrap();
    assert_eq!(bus.read_field(3, ct::GOAL_POSITION).unwrap(), 1300);
    bus.write_field(3, ct::GOAL_POSITION, 1500).unwrap();
    // 200 ticks at 2000 ticks/s: there within 0.1 s plus scheduling slack.
    let mut p = 0;
    for _ in 0..100 {
        std::thread::sleep(Duration::from_millis(10));
        p = bus.read_field(3, ct::PRESENT_POSITION).unwrap();
        if p == 1500 {
            break;
        }
    }
    assert_eq!(p, 1500);
    assert!(emu.servo(3).unwrap().torque_enabled());
}

#[test]
fn corrupt_replies_are_retried_then_reported() {
    let (emu, mut bus) = nine();
    emu.set_faults(
        5,
        ServoFaults {
            corrupt_replies: 2,
            ..Default::default()
        },
    );
    let ids: Vec<u8> = (1..=9).collect();
    let data = bus
        .sync_read(&ids, ct::PRESENT_POSITION.address, 4)
        .unwrap();
    assert_eq!(data[4], 1500i32.to_le_bytes());
    // Exactly two corrupt replies; at least two retries (a loaded machine may add one).
    assert!(bus.stats().retries >= 2);
    assert_eq!(bus.stats().corrupt_frames, 2);

    emu.set_faults(
        5,
        ServoFaults {
            corrupt_replies: u32::MAX,
            ..Default::default()
        },
    );
    let err = bus.read_field(5, ct::PRESENT_POSITION).unwrap_err();
    match &err {
        DxlError::NoReply {
            missing,
            attempts,
            detail,
            instruction,
            ..
        } => {
            assert_eq!(missing, &vec![5]);
            assert_eq!(*attempts, CONFIG.retries + 1);
            assert_eq!(*instruction, Instruction::Read);
            assert!(detail.contains("CRC mismatch"), "{detail}");
        }
        other => panic!("expected NoReply, got {other:?}"),
    }
}

#[test]
fn dead_servo_gives_bounded_retries_then_an_error_naming_it() {
    let (emu, mut bus) = nine();
    emu.set_faults(
        7,
        ServoFaults {
            silent: true,
            ..Default::default()
        },
    );
    let before = emu.packets_received();
    let ids: Vec<u8> = (1..=9).collect();
    let err = bus
        .sync_read(&ids, ct::PRESENT_POSITION.address, 4)
        .unwrap_err();
    assert_eq!(
        emu.packets_received() - before,
        u64::from(CONFIG.retries) + 1
    );
    assert_eq!(err.ids(), vec![7]);
    let text = err.to_string();
    assert!(text.contains("[7]") && text.contains("4 attempt"), "{text}");
    // The others still answer.
    assert!(bus.ping(6).is_ok());
    assert!(matches!(bus.ping(7), Err(DxlError::NoReply { .. })));
}

#[test]
fn eeprom_write_with_torque_on_is_refused_clearly() {
    let (emu, mut bus) = nine();
    bus.write_field(2, ct::TORQUE_ENABLE, 1).unwrap();
    let err = bus.write_field(2, ct::OPERATING_MODE, 5).unwrap_err();
    match &err {
        DxlError::Status { id: 2, code, .. } => assert_eq!(*code, ErrorCode::Access),
        other => panic!("expected an access error, got {other:?}"),
    }
    assert!(
        err.to_string().contains("EEPROM written with torque on"),
        "{err}"
    );
    assert_eq!(emu.servo(2).unwrap().get(ct::OPERATING_MODE), 3);
    // With torque off the same write goes through.
    bus.write_field(2, ct::TORQUE_ENABLE, 0).unwrap();
    bus.write_field(2, ct::OPERATING_MODE, 5).unwrap();
    assert_eq!(bus.read_field(2, ct::OPERATING_MODE).unwrap(), 5);
}

#[test]
fn control_table_rules_give_the_manual_error_numbers() {
    let (_emu, mut bus) = nine();
    let code = |e: DxlError| match e {
        DxlError::Status { code, .. } => code,
        other => panic!("expected a status error, got {other:?}"),
    };
    // Read-only field.
    assert_eq!(
        code(bus.write_field(1, ct::PRESENT_POSITION, 5).unwrap_err()),
        ErrorCode::Access
    );
    // Two bytes of a four-byte field.
    assert_eq!(
        code(
            bus.write(1, ct::GOAL_POSITION.address, &[1, 2])
                .unwrap_err()
        ),
        ErrorCode::DataLength
    );
    // Beyond Max Position Limit.
    bus.write_field(1, ct::MAX_POSITION_LIMIT, 3000).unwrap();
    assert_eq!(
        code(bus.write_field(1, ct::GOAL_POSITION, 3001).unwrap_err()),
        ErrorCode::DataLimit
    );
    // Not an operating mode.
    assert_eq!(
        code(bus.write_field(1, ct::OPERATING_MODE, 2).unwrap_err()),
        ErrorCode::DataRange
    );
}

#[test]
fn secondary_id_makes_one_write_move_both_motors() {
    let (emu, mut bus) = nine();
    bus.write_field(3, ct::SECONDARY_ID, 2).unwrap();
    bus.write_field(2, ct::TORQUE_ENABLE, 1).unwrap(); // reaches 3 through its shadow ID
    assert!(emu.servo(3).unwrap().torque_enabled());
    bus.sync_write_field(ct::GOAL_POSITION, &[(1, 1100), (2, 1234)])
        .unwrap();
    // A sync write has no reply: a ping behind it on the line marks it executed.
    bus.ping(1).unwrap();
    assert_eq!(emu.servo(2).unwrap().goal_position(), 1234);
    assert_eq!(emu.servo(3).unwrap().goal_position(), 1234);
}

#[test]
fn only_the_primary_answers_a_packet_to_a_shared_id() {
    let servos = (1..=3)
        .map(|id| EmulatedServo::new(id, XM540_W270, 2048))
        .collect();
    let (emu, mut port) = EmulatedBus::start(servos, EmulatorConfig::default()).unwrap();
    emu.with_servo(3, |s| s.set(ct::SECONDARY_ID, 2)).unwrap();
    let packet = InstructionPacket::write(2, ct::GOAL_POSITION.address, &1250u32.to_le_bytes());
    port.write_all(&packet.encode()).unwrap();
    port.set_read_timeout(Duration::from_millis(50)).unwrap();
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 256];
    while let Ok(n) = port.read(&mut buf) {
        decoder.push(&buf[..n]);
    }
    let mut ids = Vec::new();
    while let Some(frame) = decoder.next_frame() {
        ids.push(frame.unwrap().into_status().unwrap().id);
    }
    assert_eq!(ids, vec![2]);
    assert_eq!(emu.servo(2).unwrap().goal_position(), 1250);
    assert_eq!(emu.servo(3).unwrap().goal_position(), 1250);
}

#[test]
fn latency_beyond_the_timeout_is_a_timeout_and_reboot_clears_hardware_errors() {
    let (emu, mut bus) = nine();
    emu.with_servo(8, |s| s.raise_hardware_error(0x20)).unwrap();
    bus.ping(8).unwrap();
    assert_eq!(bus.alerts(), &[8]);
    assert_eq!(bus.read_field(8, ct::HARDWARE_ERROR_STATUS).unwrap(), 0x20);
    bus.reboot(8).unwrap();
    bus.ping(8).unwrap();
    assert!(bus.alerts().is_empty());

    // Replies later than all four attempts together (4 × 20 ms) are a timeout. (A reply
    // that is late for one attempt but lands in the next is accepted: the protocol has no
    // sequence numbers, and the request was identical.)
    emu.set_latency(Duration::from_millis(100));
    let err = bus.ping(1).unwrap_err();
    assert!(err.to_string().contains("timed out"), "{err}");
    emu.set_latency(Duration::from_millis(5));
    std::thread::sleep(Duration::from_millis(150));
    assert!(bus.ping(2).is_ok());
}

#[test]
fn invalid_requests_are_rejected_before_the_line() {
    let (_emu, mut bus) = nine();
    assert!(matches!(bus.ping(253), Err(DxlError::InvalidRequest(_))));
    assert!(matches!(
        bus.sync_read(&[], 132, 4),
        Err(DxlError::InvalidRequest(_))
    ));
}
