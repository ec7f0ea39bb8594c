//! Protocol 2.0 packets: golden bytes from the ROBOTIS e-manual examples, CRC, byte
//! stuffing and the decoder's handling of garbage, partial and corrupt input.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::devices::dynamixel::crc::crc16;
use geomvla_recorder::devices::dynamixel::packet::{encode_frame, stuff, unstuff};
use geomvla_recorder::devices::dynamixel::{
    Decoder, ErrorCode, FrameError, InstructionPacket, StatusError, StatusPacket,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn decode_one(bytes: &[u8]) -> StatusPacket {
    let mut d = Decoder::new();
    d.push(bytes);
    d.next_frame().unwrap().unwrap().into_status().unwrap()
}

#[test]
fn manual_instruction_examples_encode_exactly() {
    // Ping ID 1.
    assert_eq!(
        InstructionPacket::ping(1).encode(),
        hex("FF FF FD 00 01 03 00 01 19 4E")
    );
    // Read Present Position (132, 4 bytes) of ID 1.
    assert_eq!(
        InstructionPacket::read(1, 132, 4).encode(),
        hex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
    );
    // Write Goal Position 512 to ID 1.
    assert_eq!(
        InstructionPacket::write(1, 116, &512u32.to_le_bytes()).encode(),
        hex("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")
    );
    // Reboot ID 1.
    assert_eq!(
        InstructionPacket::reboot(1).encode(),
        hex("FF FF FD 00 01 03 00 08 2F 4E")
    );
    // Sync read Present Position of IDs 1 and 2.
    assert_eq!(
        InstructionPacket::sync_read(132, 4, &[1, 2]).encode(),
        hex("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")
    );
    // Sync write Goal Position 150 to ID 1 and 170 to ID 2.
    let a = 150u32.to_le_bytes();
    let b = 170u32.to_le_bytes();
    assert_eq!(
        InstructionPacket::sync_write(116, 4, &[(1, &a), (2, &b)]).encode(),
        hex("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87")
    );
}

#[test]
fn manual_status_examples_decode() {
    // Ping reply of an XM430-W210 (model 1030), firmware 38.
    let ping = hex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D");
    let s = decode_one(&ping);
    assert_eq!(
        (s.id, s.error, s.params.clone()),
        (1, StatusError::default(), vec![0x06, 0x04, 0x26])
    );
    assert_eq!(s.encode(), ping);
    // Present Position 166 of ID 1.
    let read = hex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0");
    let s = decode_one(&read);
    assert_eq!(s.params, 166u32.to_le_bytes());
    assert_eq!(s.encode(), read);
    // Write acknowledged.
    let ack = hex("FF FF FD 00 01 04 00 55 00 A1 0C");
    assert_eq!(decode_one(&ack).params, Vec::<u8>::new());
}

#[test]
fn crc_is_the_robotis_crc16() {
    // CRC-16/BUYPASS (poly 0x8005, init 0) check value.
    assert_eq!(crc16(b"123456789"), 0xFEE8);
    let ping = hex("FF FF FD 00 01 03 00 01");
    assert_eq!(crc16(&ping), 0x4E19);
}

#[test]
fn status_error_byte_round_trips() {
    for byte in [
        0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x80, 0x87, 0x0C,
    ] {
        assert_eq!(StatusError::from_byte(byte).to_byte(), byte);
    }
    let e = StatusError::from_byte(0x87);
    assert!(e.alert);
    assert_eq!(e.code, Some(ErrorCode::Access));
    assert_eq!(StatusError::from_byte(0x80).code, None);
}

#[test]
fn stuffing_inserts_fd_after_header_pattern() {
    assert_eq!(stuff(&hex("FF FF FD")), hex("FF FF FD FD"));
    assert_eq!(stuff(&hex("01 FF FF FD 02")), hex("01 FF FF FD FD 02"));
    assert_eq!(stuff(&hex("FF FF FD FD")), hex("FF FF FD FD FD"));
    assert_eq!(stuff(&hex("FF FF FF FD")), hex("FF FF FF FD FD"));
    assert_eq!(unstuff(&hex("FF FF FD FD FD")), hex("FF FF FD FD"));
    // A packet whose data contains the pattern: LEN counts the stuffed bytes.
    let frame = encode_frame(7, 0x03, &hex("74 00 FF FF FD 00"));
    assert_eq!(&frame[..8], &hex("FF FF FD 00 07 0A 00 03")[..]);
    assert_eq!(&frame[8..15], &hex("74 00 FF FF FD FD 00")[..]);
    let mut d = Decoder::new();
    d.push(&frame);
    assert_eq!(
        d.next_frame().unwrap().unwrap().payload,
        hex("74 00 FF FF FD 00")
    );
}

#[test]
fn stuffing_round_trips_random_data() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..2000 {
        let n = rng.random_range(0..40);
        // Bias toward FF and FD so the pattern occurs often.
        let data: Vec<u8> = (0..n)
            .map(|_| match rng.random_range(0..4) {
                0 => 0xFF,
                1 => 0xFD,
                2 => 0x00,
                _ => rng.random(),
            })
            .collect();
        let s = stuff(&data);
        assert!(
            !s.windows(4).any(|w| w == [0xFF, 0xFF, 0xFD, 0x00]),
            "{s:02X?}"
        );
        assert_eq!(unstuff(&s), data);
        let status = StatusPacket {
            id: 3,
            error: StatusError::default(),
            params: data.clone(),
        };
        let mut d = Decoder::new();
        d.push(&status.encode());
        assert_eq!(
            d.next_frame().unwrap().unwrap().into_status().unwrap(),
            status
        );
    }
}

#[test]
fn decoder_skips_garbage_and_waits_on_partial_packets() {
    let a = StatusPacket {
        id: 4,
        error: StatusError::default(),
        params: vec![1, 2, 3, 4],
    };
    let b = StatusPacket {
        id: 5,
        error: StatusError::from_byte(0x07),
        params: vec![],
    };
    let mut stream = hex("00 13 FF FF FF FD 37");
    stream.extend(a.encode());
    stream.extend(hex("FF FF"));
    stream.extend(b.encode());
    let mut d = Decoder::new();
    let mut got = Vec::new();
    // Byte by byte: every prefix is either incomplete or a whole packet.
    for &byte in &stream {
        d.push(&[byte]);
        while let Some(f) = d.next_frame() {
            got.push(f.unwrap().into_status().unwrap());
        }
    }
    assert_eq!(got, vec![a, b]);
    assert!(d.buffered() <= 3);
}

#[test]
fn decoder_reports_corrupt_packets_and_resynchronises() {
    let good = StatusPacket {
        id: 2,
        error: StatusError::default(),
        params: vec![9, 8],
    };
    let mut bad = good.encode();
    let n = bad.len();
    bad[n - 1] ^= 0xFF;
    let mut d = Decoder::new();
    d.push(&bad);
    d.push(&good.encode());
    match d.next_frame() {
        Some(Err(FrameError::Crc { id: 2, .. })) => {}
        other => panic!("expected a CRC error, got {other:?}"),
    }
    assert_eq!(
        d.next_frame().unwrap().unwrap().into_status().unwrap(),
        good
    );
    assert!(d.next_frame().is_none());

    // An impossible length field is skipped too.
    let mut d = Decoder::new();
    d.push(&hex("FF FF FD 00 01 FF 7F 55 00"));
    d.push(&good.encode());
    assert!(matches!(
        d.next_frame(),
        Some(Err(FrameError::Length { .. }))
    ));
    assert_eq!(
        d.next_frame().unwrap().unwrap().into_status().unwrap(),
        good
    );
}
