//! Files that are not (intact) geomvla episodes give clear errors naming the file.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod episode_fixture;

use std::collections::BTreeMap;

use episode_fixture::*;
use geomvla_recorder::episode::{
    EpisodeError, EpisodeReader, EpisodeWriter, WriterOptions, recover,
};

fn small_episode(path: &std::path::Path) {
    let mut w = EpisodeWriter::create(
        path,
        meta(3, &CAMERAS[..1], 160, 120, false),
        &[],
        WriterOptions {
            queue_capacity: 1024,
            chunk_size: 64 << 10,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    for k in 0..50 {
        assert!(w.record_tick(tick(k)).unwrap());
        if k % 2 == 0 {
            assert!(
                w.record_frame(frame(CAMERAS[0], 0, k / 2, 160, 120, false))
                    .unwrap()
            );
        }
    }
    w.finish(true, None).unwrap();
}

#[test]
fn foreign_file_is_not_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.mcap");
    std::fs::write(&path, "these are not the bytes you are looking for").unwrap();
    let err = EpisodeReader::open(&path).err().unwrap();
    assert!(matches!(err, EpisodeError::NotMcap { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("notes.mcap") && text.contains("not an MCAP file"),
        "{text}"
    );
    // recover refuses it the same way, without creating anything useful.
    assert!(matches!(
        recover(&path, &dir.path().join("out.mcap")),
        Err(EpisodeError::NotMcap { .. })
    ));
}

#[test]
fn foreign_mcap_is_not_an_episode() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ros_bag.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&path).unwrap(),
        ))
        .unwrap();
        let ch = w
            .add_channel(0, "/chatter", "json", &BTreeMap::new())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 1,
            log_time: 5,
            publish_time: 5,
        };
        w.write_to_known_channel(&header, b"{\"data\":\"hi\"}")
            .unwrap();
        w.finish().unwrap();
    }
    let err = EpisodeReader::open(&path).err().unwrap();
    assert!(matches!(err, EpisodeError::NotEpisode { .. }), "{err}");
    assert!(err.to_string().contains("ros_bag.mcap"), "{err}");
}

#[test]
fn damaged_chunk_is_corrupt_with_offset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000003.mcap");
    small_episode(&path);
    let mut bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    // Flip bytes in the middle of the chunk's compressed data.
    let mid = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    for b in &mut bytes[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let bad = dir.path().join("damaged.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    // Opening uses the message indexes; reading the damaged chunk fails with its offset.
    let r = EpisodeReader::open(&bad).unwrap();
    let check = |err: EpisodeError| {
        match &err {
            EpisodeError::Corrupt { offset, .. } => assert_eq!(*offset, chunk.chunk_start_offset),
            other => panic!("expected Corrupt, got {other}"),
        }
        assert!(err.to_string().contains("damaged.mcap"), "{err}");
    };
    check(r.verify().expect_err("verify finds the damage"));
    check(
        r.messages()
            .find_map(Result::err)
            .expect("iteration reaches the damaged chunk"),
    );
    // recover skips the damaged chunk and keeps every other message.
    let fixed = dir.path().join("fixed.mcap");
    let report = recover(&bad, &fixed).unwrap();
    assert_eq!(report.skipped_chunks, vec![chunk.chunk_start_offset]);
    let f = EpisodeReader::open(&fixed).unwrap();
    f.verify().unwrap();
    let original = EpisodeReader::open(&path).unwrap();
    let all = original.messages().count() as u64;
    assert!(report.messages < all && report.messages > 0);
    assert_eq!(f.messages().count() as u64, report.messages);
}

/// A middle chunk's record length is damaged, so the file cannot be walked past it: recovery
/// resynchronises at the next intact record and keeps every message of every other chunk
/// (counted against the original, chunk by chunk), and the report names the lost log-time
/// range: the one the damaged chunk's header claims.
#[test]
fn recovery_resynchronises_after_a_damaged_record_length() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000004.mcap");
    small_episode(&path);
    let mut bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 3,
        "the test needs three chunks"
    );
    let per_chunk: Vec<u64> = summary
        .chunk_indexes
        .iter()
        .map(|c| summary.stream_chunk(&bytes, c).unwrap().count() as u64)
        .collect();
    let k = summary.chunk_indexes.len() / 2;
    let chunk = &summary.chunk_indexes[k];
    let at = chunk.chunk_start_offset as usize + 1;
    bytes[at..at + 8].copy_from_slice(&(u64::MAX - 3).to_le_bytes());
    let bad = dir.path().join("damaged.mcap");
    std::fs::write(&bad, &bytes).unwrap();

    let fixed = dir.path().join("fixed.mcap");
    let report = recover(&bad, &fixed).unwrap();
    let kept: u64 = per_chunk.iter().sum::<u64>() - per_chunk[k];
    assert_eq!(report.messages, kept, "{report:?}");
    assert_eq!(
        EpisodeReader::open(&fixed).unwrap().messages().count() as u64,
        kept
    );
    assert_eq!(report.skipped_ranges.len(), 1, "{report:?}");
    assert_eq!(report.skipped_ranges[0].0, chunk.chunk_start_offset);
    // The lost range is the one the damaged chunk's (intact) header claims.
    assert_eq!(
        report.lost_time_ranges,
        vec![(chunk.message_start_time, chunk.message_end_time)]
    );
    // Without recovery the file reads as cut off at the damage, not as an error.
    let r = EpisodeReader::open(&bad).unwrap();
    assert!(!r.is_complete());
}

/// A damaged chunk whose message indexes are gone too (so opening must decode it to count its
/// messages): opening fails naming the file, and recovery skips the chunk instead of failing.
#[test]
fn recovery_skips_a_damaged_chunk_without_message_indexes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000005.mcap");
    small_episode(&path);
    let mut bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = summary.chunk_indexes[summary.chunk_indexes.len() / 2].clone();
    let mid = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    for b in &mut bytes[mid..mid + 16] {
        *b ^= 0x5a;
    }
    // Its message index records become records of an unknown kind (skipped by length).
    let mut pos = (chunk.chunk_start_offset + chunk.chunk_length) as usize;
    while bytes[pos] == 0x07 {
        bytes[pos] = 0x7f;
        pos += 9 + u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
    }
    let bad = dir.path().join("damaged.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let err = EpisodeReader::open(&bad).err().unwrap();
    assert!(err.to_string().contains("damaged.mcap"), "{err}");
    let report = recover(&bad, &dir.path().join("fixed.mcap")).unwrap();
    assert_eq!(report.skipped_chunks, vec![chunk.chunk_start_offset]);
    assert!(report.messages > 0);
}

#[test]
fn garbage_after_magic_is_corrupt() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("garbage.mcap");
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.push(0x05); // a message record where the header must be
    bytes.extend_from_slice(&4u64.to_le_bytes());
    bytes.extend_from_slice(&[1, 2, 3, 4]);
    std::fs::write(&path, &bytes).unwrap();
    let err = EpisodeReader::open(&path).err().unwrap();
    assert!(
        matches!(err, EpisodeError::Corrupt { offset: 8, .. }),
        "{err}"
    );
}

#[test]
fn writer_rejects_frames_that_do_not_match_the_camera() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000004.mcap");
    let mut w = EpisodeWriter::create(
        &path,
        meta(4, &CAMERAS[..1], 160, 120, false),
        &[],
        Default::default(),
    )
    .unwrap();
    let wrong_size = frame(CAMERAS[0], 0, 0, 80, 60, false);
    assert!(matches!(
        w.record_frame(wrong_size),
        Err(EpisodeError::Invalid { .. })
    ));
    let unknown = frame("cam_low", 0, 0, 160, 120, false);
    let err = w.record_frame(unknown).err().unwrap();
    assert!(
        err.to_string().contains("unknown camera `cam_low`"),
        "{err}"
    );
    let mut one_arm = tick(0);
    one_arm.arms.pop();
    assert!(matches!(
        w.record_tick(one_arm),
        Err(EpisodeError::Invalid { .. })
    ));
    w.finish(false, None).unwrap();
    // The file is still a valid, empty episode.
    let r = EpisodeReader::open(&path).unwrap();
    assert!(r.is_complete());
    assert_eq!(r.messages().count(), 0);
}

/// With a full queue the producer is not blocked: items are dropped, counted, reported in the
/// health record, and everything accepted is in the file.
#[test]
fn full_queue_drops_and_counts() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000005.mcap");
    let mut w = EpisodeWriter::create(
        &path,
        meta(5, &CAMERAS[..1], 640, 480, false),
        &[],
        WriterOptions {
            queue_capacity: 1,
            encoder_threads: 1,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let f = frame(CAMERAS[0], 0, 0, 640, 480, false);
    let mut accepted = 0u64;
    for j in 0..40 {
        let mut fj = f.clone();
        fj.stamp_ns = frame_stamp(j);
        // A 640×480 JPEG takes milliseconds; a clone and a try-send take microseconds.
        if w.record_frame(fj).unwrap() {
            accepted += 1;
        }
    }
    let dropped = w.dropped();
    assert_eq!(accepted + dropped, 40);
    assert!(
        dropped > 0,
        "a one-slot queue fed 40 frames at once must drop some"
    );
    let summary = w.finish(true, None).unwrap();
    let health = summary.meta.health.unwrap();
    assert_eq!(health.dropped_frames, dropped);
    let r = EpisodeReader::open(&path).unwrap();
    let color = r
        .channel(&geomvla_recorder::episode::topics::color(CAMERAS[0]))
        .unwrap();
    assert_eq!(color.message_count, accepted);
}
