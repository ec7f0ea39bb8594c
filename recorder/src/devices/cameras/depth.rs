//! Depth from UVC depth cameras and its pairing with colour.
//!
//! RealSense D4xx cameras (the D405 included) expose depth through the standard UVC driver as
//! a V4L2 node in the `Z16` format; other UVC depth cameras use `Z16` or `Y16`. Both are one
//! little-endian `u16` count per pixel, 0 meaning no value; the count times the camera's depth
//! unit (metres per count: 0.001 on the D435, 0.0001 on the D405 by default) is the z
//! distance. [`decode_depth16`] turns a buffer into the frames' millimetres.
//!
//! A colour and a depth node stream on their own clocks. [`FramePairer`] pairs each colour
//! frame with the depth frame nearest in capture time, within half a frame period, and counts
//! the frames of either stream left unpaired.

use std::collections::VecDeque;

use crate::station::frame::DEPTH_INVALID;

/// `V4L2_PIX_FMT_Z16`: 16-bit depth counts (RealSense, most UVC depth cameras).
pub const PIX_Z16: u32 = u32::from_le_bytes(*b"Z16 ");
/// `V4L2_PIX_FMT_Y16`: 16-bit greyscale, used for depth by some UVC cameras.
pub const PIX_Y16: u32 = u32::from_le_bytes(*b"Y16 ");

/// Decodes a 16-bit depth buffer of `width`×`height` pixels whose rows start every
/// `bytes_per_line` bytes (at least `2·width`) into millimetres: count × `unit_m`, rounded.
/// A zero count, and a depth beyond the frame format's 65.534 m, is [`DEPTH_INVALID`].
pub fn decode_depth16(
    data: &[u8],
    width: usize,
    height: usize,
    bytes_per_line: usize,
    unit_m: f64,
) -> Result<Vec<u16>, String> {
    if !(unit_m.is_finite() && unit_m > 0.0) {
        return Err(format!(
            "depth unit must be a positive number of metres per count, got {unit_m}"
        ));
    }
    let stride = bytes_per_line.max(2 * width);
    let need = stride * height.saturating_sub(1) + 2 * width;
    if height > 0 && data.len() < need {
        return Err(format!(
            "short depth frame: {} bytes for {width}×{height} at {stride} bytes per row (need {need})",
            data.len()
        ));
    }
    let mm_per_count = unit_m * 1000.0;
    let mut out = Vec::with_capacity(width * height);
    for row in 0..height {
        let line = &data[row * stride..row * stride + 2 * width];
        out.extend(line.chunks_exact(2).map(|b| {
            let count = u16::from_le_bytes([b[0], b[1]]);
            let mm = (f64::from(count) * mm_per_count).round();
            if count == 0 || mm >= f64::from(u16::MAX) {
                DEPTH_INVALID
            } else {
                mm.max(1.0) as u16
            }
        }));
    }
    Ok(out)
}

/// Counts of a [`FramePairer`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PairingStats {
    /// Colour frames given a depth frame.
    pub paired: u64,
    /// Colour frames with no depth frame within half a period (dropped).
    pub unpaired_color: u64,
    /// Depth frames no colour frame took (dropped).
    pub unpaired_depth: u64,
}

/// Pairs colour frames with depth frames by capture time (nanoseconds): each colour frame
/// takes the depth frame nearest to it, if that is within `tolerance_ns` (half a frame
/// period), once both sides of it have arrived or the depth stream has moved past it.
#[derive(Debug)]
pub struct FramePairer<D> {
    tolerance_ns: u64,
    depth: VecDeque<(u64, D)>,
    stats: PairingStats,
}

impl<D> FramePairer<D> {
    /// A pairer for streams at `fps` frames per second (tolerance: half a period).
    pub fn new(fps: f64) -> Self {
        let tolerance_ns = if fps.is_finite() && fps > 0.0 {
            (0.5e9 / fps) as u64
        } else {
            0
        };
        Self {
            tolerance_ns,
            depth: VecDeque::new(),
            stats: PairingStats::default(),
        }
    }

    /// Half a frame period, nanoseconds.
    pub fn tolerance_ns(&self) -> u64 {
        self.tolerance_ns
    }

    /// Adds a depth frame captured at `stamp_ns` (streams deliver in capture order).
    pub fn push_depth(&mut self, stamp_ns: u64, frame: D) {
        self.depth.push_back((stamp_ns, frame));
    }

    /// Whether a colour frame at `stamp_ns` can be decided: a depth frame captured at or after
    /// it has arrived, so no later depth frame can be nearer.
    pub fn ready(&self, stamp_ns: u64) -> bool {
        self.depth.back().is_some_and(|(s, _)| *s >= stamp_ns)
    }

    /// Pairs the colour frame captured at `stamp_ns`: the nearest queued depth frame within
    /// the tolerance (ties go to the earlier one), or `None` (counted as unpaired). Depth
    /// frames older than the chosen one, or too old for this colour frame, are dropped and
    /// counted.
    pub fn pair(&mut self, stamp_ns: u64) -> Option<D> {
        // Depth frames too old for this colour frame can match no later one either.
        while let Some((s, _)) = self.depth.front() {
            if *s + self.tolerance_ns < stamp_ns {
                self.depth.pop_front();
                self.stats.unpaired_depth += 1;
            } else {
                break;
            }
        }
        let best = self
            .depth
            .iter()
            .enumerate()
            .map(|(i, (s, _))| (i, s.abs_diff(stamp_ns)))
            .filter(|(_, d)| *d <= self.tolerance_ns)
            .min_by_key(|(_, d)| *d)
            .map(|(i, _)| i);
        let Some(i) = best else {
            self.stats.unpaired_color += 1;
            return None;
        };
        for _ in 0..i {
            self.depth.pop_front();
            self.stats.unpaired_depth += 1;
        }
        self.stats.paired += 1;
        self.depth.pop_front().map(|(_, d)| d)
    }

    /// What was paired and dropped so far.
    pub fn stats(&self) -> PairingStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn buffer(counts: &[u16], width: usize, stride: usize) -> Vec<u8> {
        let mut out = Vec::new();
        for row in counts.chunks(width) {
            let start = out.len();
            for c in row {
                out.extend_from_slice(&c.to_le_bytes());
            }
            out.resize(start + stride, 0xAB);
        }
        out
    }

    #[test]
    fn z16_and_y16_counts_decode_to_millimetres_with_the_unit() {
        assert_eq!(&PIX_Z16.to_le_bytes(), b"Z16 ");
        assert_eq!(&PIX_Y16.to_le_bytes(), b"Y16 ");
        let counts = [0u16, 1, 4999, 5000, 12345, 65535];
        // D435-style: 1 mm per count, rows padded to 16 bytes.
        let b = buffer(&counts, 3, 16);
        assert_eq!(
            decode_depth16(&b, 3, 2, 16, 0.001).unwrap(),
            [DEPTH_INVALID, 1, 4999, 5000, 12345, DEPTH_INVALID],
            "65535 mm does not fit below the format's ceiling"
        );
        // D405-style: 0.1 mm per count (4999 → 499.9 → 500 mm), unpadded rows.
        let b = buffer(&counts, 6, 12);
        assert_eq!(
            decode_depth16(&b, 6, 1, 12, 0.0001).unwrap(),
            [DEPTH_INVALID, 1, 500, 500, 1235, 6554]
        );
        // 10 mm per count: 12345 counts is 123.45 m, past the frame format.
        assert_eq!(
            decode_depth16(&buffer(&[4, 12345], 2, 4), 2, 1, 4, 0.01).unwrap(),
            [40, DEPTH_INVALID]
        );
    }

    #[test]
    fn short_buffers_and_bad_units_are_refused() {
        let b = buffer(&[1, 2, 3, 4], 2, 4);
        let e = decode_depth16(&b[..7], 2, 2, 4, 0.001).unwrap_err();
        assert!(e.contains("short depth frame: 7 bytes"), "{e}");
        for unit in [0.0, -0.001, f64::NAN] {
            assert!(decode_depth16(&b, 2, 2, 4, unit).is_err());
        }
    }

    #[test]
    fn colour_frames_take_the_nearest_depth_frame_within_half_a_period() {
        // 30 fps: 33.3 ms period, 16.7 ms tolerance. Depth runs 5 ms behind colour, with
        // depth frame 3 lost and a colour frame at 100 ms between depth frames 2 and 4.
        let ms = 1_000_000u64;
        let mut p = FramePairer::new(30.0);
        assert_eq!(p.tolerance_ns(), 16_666_666);
        for (k, s) in [5u64, 38, 72, 138, 172].iter().enumerate() {
            p.push_depth(s * ms, k);
        }
        assert!(p.ready(33 * ms) && !p.ready(200 * ms));
        assert_eq!(p.pair(0), Some(0));
        assert_eq!(p.pair(33 * ms), Some(1));
        assert_eq!(p.pair(67 * ms), Some(2));
        // 100 ms: depth at 72 (28 ms) and 138 (38 ms) are both too far.
        assert_eq!(p.pair(100 * ms), None);
        // 167 ms: depth 138 (29 ms) is too far and is dropped; 172 (5 ms) is taken.
        assert_eq!(p.pair(167 * ms), Some(4));
        assert_eq!(
            p.stats(),
            PairingStats {
                paired: 4,
                unpaired_color: 1,
                unpaired_depth: 1,
            }
        );
    }

    #[test]
    fn the_nearer_of_two_candidates_wins_and_the_older_is_dropped() {
        let ms = 1_000_000u64;
        let mut p = FramePairer::new(10.0); // 50 ms tolerance
        p.push_depth(70 * ms, "a");
        p.push_depth(95 * ms, "b");
        p.push_depth(140 * ms, "c");
        assert_eq!(p.pair(100 * ms), Some("b"));
        assert_eq!(p.stats().unpaired_depth, 1, "a was skipped");
        assert_eq!(p.pair(130 * ms), Some("c"));
        assert_eq!(p.pair(250 * ms), None);
        assert_eq!(
            p.stats(),
            PairingStats {
                paired: 2,
                unpaired_color: 1,
                unpaired_depth: 1,
            }
        );
    }
}
