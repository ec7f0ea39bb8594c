//! Episode writer throughput: 3 cameras 640×480 at 30 fps + two arms at 50 Hz.
//!
//! Run: `cargo bench --profile dev -p geomvla-recorder --bench episode_write`
//! Prints JPEG cost per frame, sustained frames/s with the queue kept full, the real-time
//! factor, drops when paced in real time, and MB per minute of episode.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

#[path = "../tests/episode_fixture/mod.rs"]
mod fixture;

use std::time::{Duration, Instant};

use fixture::*;
use geomvla_recorder::episode::messages::{jpeg_msg, u16_image_msg};
use geomvla_recorder::episode::{EpisodeWriter, WriterOptions};
use geomvla_recorder::station::frame::RgbdFrame;
use prost::Message;

const W: u32 = 640;
const H: u32 = 480;
/// Seconds of episode time per run.
const EPISODE_S: u64 = 10;

fn pool() -> Vec<Vec<RgbdFrame>> {
    CAMERAS
        .iter()
        .enumerate()
        .map(|(c, cam)| (0..8).map(|j| frame(cam, c, j, W, H, false)).collect())
        .collect()
}

/// Feeds `EPISODE_S` seconds of episode. `paced`: in real time, counting drops; otherwise as
/// fast as the writer accepts (retrying dropped items). Returns (wall s, file bytes, drops).
fn run(pool: &[Vec<RgbdFrame>], options: WriterOptions, paced: bool) -> (f64, u64, u64) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000000.mcap");
    let mut w = EpisodeWriter::create(&path, meta(0, &CAMERAS, W, H, false), &[], options).unwrap();
    let ticks = EPISODE_S * 50;
    let frames = EPISODE_S * 30;
    let start = Instant::now();
    let (mut k, mut j) = (0u64, 0u64);
    while k < ticks || j < frames {
        let tick_t = k * TICK_NS;
        let frame_t = FRAME_OFFSET_NS + j * FRAME_NS;
        let is_tick = j >= frames || (k < ticks && tick_t <= frame_t);
        let t = if is_tick { tick_t } else { frame_t };
        if paced {
            let due = Duration::from_nanos(t);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        if is_tick {
            while !w.record_tick(tick_at(k, T0 + tick_t)).unwrap() && !paced {
                std::thread::sleep(Duration::from_micros(200));
            }
            k += 1;
        } else {
            for (c, p) in pool.iter().enumerate() {
                let mut f = p[(j % 8) as usize].clone();
                f.stamp_ns = T0 + frame_t;
                while !w.record_frame(f.clone()).unwrap() && !paced {
                    std::thread::sleep(Duration::from_micros(200));
                }
                let _ = c;
            }
            j += 1;
        }
    }
    let drops = w.dropped();
    let summary = w.finish(true, None).unwrap();
    (start.elapsed().as_secs_f64(), summary.bytes, drops)
}

fn main() {
    let pool = pool();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "episode_write: 3 cameras {W}×{H} @ 30 fps + 2 arms @ 50 Hz, {EPISODE_S} s of episode, {cores} cores"
    );

    // JPEG cost per frame on one thread.
    for quality in [75u8, 90] {
        let n = 30;
        let t = Instant::now();
        let mut bytes = 0;
        for i in 0..n {
            let f = &pool[i % 3][i % 8];
            bytes += jpeg_msg(0, "cam", &f.color, W, H, quality)
                .unwrap()
                .data
                .len();
        }
        let per = t.elapsed().as_secs_f64() / n as f64;
        println!(
            "  JPEG q{quality}: {:.1} ms/frame ({:.0} frames/s per thread), {:.0} KB/frame",
            per * 1e3,
            1.0 / per,
            bytes as f64 / n as f64 / 1024.0
        );
    }

    // The writer thread's share: protobuf + zstd (level 1) of depth images alone.
    for zstd_threads in [0u32, 2] {
        let dir = tempfile::tempdir().unwrap();
        let file = std::fs::File::create(dir.path().join("depth.mcap")).unwrap();
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(zstd_threads)
            .chunk_size(Some(8 << 20))
            .disable_seeking(true)
            .create(std::io::BufWriter::new(file))
            .unwrap();
        let ch = w
            .add_channel(0, "/depth", "protobuf", &Default::default())
            .unwrap();
        let n = 90;
        let t = Instant::now();
        for i in 0..n {
            let f = &pool[i % 3][i % 8];
            let msg = u16_image_msg(0, "cam", &f.depth_mm, W, H, "16UC1").encode_to_vec();
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            };
            w.write_to_known_channel(&header, &msg).unwrap();
        }
        w.finish().unwrap();
        let per = t.elapsed().as_secs_f64() / n as f64;
        println!(
            "  depth 16UC1 protobuf + zstd-1 chunking, {zstd_threads} zstd worker threads: \
             {:.1} ms/frame ({:.0} frames/s)",
            per * 1e3,
            1.0 / per
        );
    }

    for threads in [1usize, 2] {
        let options = WriterOptions {
            encoder_threads: threads,
            ..WriterOptions::default()
        };
        let (wall, bytes, _) = run(&pool, options, false);
        let frames = (EPISODE_S * 30 * 3) as f64;
        println!(
            "  unpaced, {threads} encoder thread(s): {:.1} camera frames/s sustained, \
             real-time factor {:.2} (needs ≥ 1.0 for 90 frames/s), {:.0} MB per minute",
            frames / wall,
            EPISODE_S as f64 / wall,
            bytes as f64 / 1e6 / EPISODE_S as f64 * 60.0
        );
    }

    let (wall, bytes, drops) = run(&pool, WriterOptions::default(), true);
    println!(
        "  paced in real time, defaults (2 encoders, queue 64): {drops} items dropped \
         of {} queued, wall {wall:.1} s, {:.0} MB per minute",
        EPISODE_S * (50 + 90),
        bytes as f64 / 1e6 / EPISODE_S as f64 * 60.0
    );
}
