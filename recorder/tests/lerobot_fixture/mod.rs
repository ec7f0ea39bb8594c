//! Shared setup of the LeRobot export tests: recorded sim sessions, a minimal MP4 sample-table
//! reader (enough for one H.264 track, to check timing and key frames independently of the
//! muxer) and H.264 decoding with openh264.

#![allow(dead_code)]

use std::path::Path;

use geomvla_recorder::clock::Pacing;
use geomvla_recorder::lifecycle::LifecycleConfig;
use geomvla_recorder::sim::Task;

use crate::record_fixture::{S, scripted_recorder, small_station};

/// Records `episodes` scripted stack_blocks episodes of `seconds` each into `dir` (160×120
/// cameras, simulated pacing).
pub fn record_session(dir: &Path, episodes: u32, seconds: f64) {
    let lifecycle = LifecycleConfig {
        countdown_ns: 0,
        time_limit_ns: (seconds * S as f64) as u64,
        reset_ns: 0,
        episodes,
    };
    let recorder = scripted_recorder(
        small_station(),
        Task::StackBlocks,
        dir,
        lifecycle,
        Pacing::Simulated,
    )
    .with_sim_cameras();
    recorder.run().unwrap();
}

/// The one video track of an MP4 file, read from its sample tables.
#[derive(Debug)]
pub struct Mp4Track {
    /// `mdhd` timescale.
    pub timescale: u32,
    /// Per sample, its duration (from `stts`).
    pub durations: Vec<u32>,
    /// 0-based indices of the sync samples (`stss`).
    pub sync: Vec<usize>,
    /// Per sample, the access unit as Annex B (SPS and PPS before every sync sample).
    pub samples: Vec<Vec<u8>>,
}

fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The boxes directly inside `data`: (type, payload).
fn boxes(data: &[u8]) -> Vec<([u8; 4], &[u8])> {
    let mut out = Vec::new();
    let mut at = 0;
    while at + 8 <= data.len() {
        let size = be32(data, at) as usize;
        let kind = [data[at + 4], data[at + 5], data[at + 6], data[at + 7]];
        assert!(size >= 8 && at + size <= data.len(), "bad box size");
        out.push((kind, &data[at + 8..at + size]));
        at += size;
    }
    out
}

fn child<'a>(data: &'a [u8], kind: &[u8; 4]) -> &'a [u8] {
    boxes(data)
        .into_iter()
        .find(|(k, _)| k == kind)
        .unwrap_or_else(|| panic!("no {} box", String::from_utf8_lossy(kind)))
        .1
}

/// Reads the first track of the MP4 file at `path`.
pub fn read_mp4(path: &Path) -> Mp4Track {
    let file = std::fs::read(path).unwrap();
    let moov = child(&file, b"moov");
    let mdia = child(child(moov, b"trak"), b"mdia");
    let mdhd = child(mdia, b"mdhd");
    let timescale = if mdhd[0] == 1 {
        be32(mdhd, 20)
    } else {
        be32(mdhd, 12)
    };
    let stbl = child(child(mdia, b"minf"), b"stbl");
    // stsd → avc1 (78 bytes of sample entry) → avcC.
    let stsd = child(stbl, b"stsd");
    let avc1 = &stsd[8..];
    assert_eq!(&avc1[4..8], b"avc1");
    let avcc = child(&avc1[8 + 78..be32(avc1, 0) as usize], b"avcC");
    let mut params = Vec::new();
    let mut at = 5;
    for _ in 0..2 {
        let count = (avcc[at] & 0x1f) as usize;
        at += 1;
        for _ in 0..count {
            let len = u16::from_be_bytes([avcc[at], avcc[at + 1]]) as usize;
            params.extend_from_slice(&[0, 0, 0, 1]);
            params.extend_from_slice(&avcc[at + 2..at + 2 + len]);
            at += 2 + len;
        }
    }
    let stts = child(stbl, b"stts");
    let mut durations = Vec::new();
    for e in 0..be32(stts, 4) as usize {
        let (count, delta) = (be32(stts, 8 + 8 * e), be32(stts, 12 + 8 * e));
        durations.extend(std::iter::repeat_n(delta, count as usize));
    }
    let stss = child(stbl, b"stss");
    let sync: Vec<usize> = (0..be32(stss, 4) as usize)
        .map(|e| be32(stss, 8 + 4 * e) as usize - 1)
        .collect();
    let stsz = child(stbl, b"stsz");
    assert_eq!(be32(stsz, 4), 0, "one size for every sample");
    let sizes: Vec<usize> = (0..be32(stsz, 8) as usize)
        .map(|i| be32(stsz, 12 + 4 * i) as usize)
        .collect();
    let stsc = child(stbl, b"stsc");
    let stco = child(stbl, b"stco");
    assert_eq!(
        be32(stco, 4),
        1,
        "the muxer writes all samples in one chunk"
    );
    assert_eq!(be32(stsc, 4), 1);
    let mut offset = be32(stco, 8) as usize;
    let mut samples = Vec::new();
    for (i, &size) in sizes.iter().enumerate() {
        let mut au = if sync.contains(&i) {
            params.clone()
        } else {
            Vec::new()
        };
        let mut at = offset;
        while at < offset + size {
            let len = be32(&file, at) as usize;
            au.extend_from_slice(&[0, 0, 0, 1]);
            au.extend_from_slice(&file[at + 4..at + 4 + len]);
            at += 4 + len;
        }
        samples.push(au);
        offset += size;
    }
    Mp4Track {
        timescale,
        durations,
        sync,
        samples,
    }
}

/// Decodes every sample of `track` to RGB8 with openh264.
pub fn decode_track(track: &Mp4Track) -> Vec<(usize, usize, Vec<u8>)> {
    use openh264::decoder::Decoder;
    use openh264::formats::YUVSource;
    let mut decoder = Decoder::new().unwrap();
    let mut out = Vec::new();
    for au in &track.samples {
        let yuv = decoder.decode(au).unwrap().expect("one picture per sample");
        let (w, h) = yuv.dimensions();
        let mut rgb = vec![0; w * h * 3];
        yuv.write_rgb8(&mut rgb);
        out.push((w, h, rgb));
    }
    out
}

/// Peak signal-to-noise ratio of two 8-bit images, dB.
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}
