//! Feature statistics as LeRobot stores them (`meta/stats.json` and the `stats/…` columns of
//! the episodes table): min, max, mean, std, count and the q01, q10, q50, q90, q99 quantiles.
//!
//! Vectors and scalars get exact statistics over their frames (quantiles interpolated linearly
//! between order statistics, numpy's default). Colour images get per-channel statistics of the
//! pixel values scaled to [0, 1], exact too, from 256-bin histograms; depth maps stay in
//! millimetres (LeRobot does not rescale depth).

use serde_json::{Value, json};

/// The quantiles LeRobot reports, with their keys.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// How a feature's statistics are shaped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StatsShape {
    /// One value per element of a vector (scalars are vectors of one).
    Vector,
    /// One value per channel, shaped `[C][1][1]` (images and depth maps).
    Channels,
}

/// The statistics of one feature.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureStats {
    /// Shape of every statistic but `count`.
    pub shape: StatsShape,
    /// Per element (or channel).
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// In [`QUANTILES`] order.
    pub quantiles: [Vec<f64>; 5],
    /// Frames the statistics cover.
    pub count: u64,
}

impl FeatureStats {
    /// Exact statistics of frames of `dim` values each (`values` frame-major).
    pub fn of_vectors(values: &[f64], dim: usize) -> Self {
        let n = values.len().checked_div(dim).unwrap_or(0);
        let mut out = Self::empty(StatsShape::Vector, dim, n as u64);
        let mut column = Vec::with_capacity(n);
        for d in 0..dim {
            column.clear();
            column.extend(values.iter().skip(d).step_by(dim).copied());
            column.sort_by(f64::total_cmp);
            if column.is_empty() {
                continue;
            }
            let mean = column.iter().sum::<f64>() / n as f64;
            let var = column.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
            out.min[d] = column[0];
            out.max[d] = column[n - 1];
            out.mean[d] = mean;
            out.std[d] = var.sqrt();
            for (q, (_, p)) in QUANTILES.iter().enumerate() {
                out.quantiles[q][d] = interpolate(n, *p, |k| column[k]);
            }
        }
        out
    }

    /// Exact per-channel statistics of the values a histogram counted.
    pub fn of_histogram(histogram: &ChannelHistogram) -> Self {
        let scale = histogram.scale;
        let mut out = Self::empty(StatsShape::Channels, histogram.bins.len(), histogram.frames);
        for (c, h) in histogram.bins.iter().enumerate() {
            let n: u64 = h.iter().sum();
            if n == 0 {
                continue;
            }
            let (mut sum, mut sum_sq) = (0.0, 0.0);
            for (v, &k) in h.iter().enumerate() {
                let x = v as f64 * scale;
                sum += x * k as f64;
                sum_sq += x * x * k as f64;
            }
            let mean = sum / n as f64;
            out.mean[c] = mean;
            out.std[c] = (sum_sq / n as f64 - mean * mean).max(0.0).sqrt();
            let first = h.iter().position(|&k| k > 0).unwrap_or(0);
            let last = h.iter().rposition(|&k| k > 0).unwrap_or(0);
            out.min[c] = first as f64 * scale;
            out.max[c] = last as f64 * scale;
            // Cumulative counts: the k-th smallest value is the first bin whose count passes k.
            let mut cumulative = Vec::with_capacity(h.len());
            let mut acc = 0u64;
            for &k in h {
                acc += k;
                cumulative.push(acc);
            }
            let order = |k: usize| cumulative.partition_point(|&c| c <= k as u64) as f64 * scale;
            for (q, (_, p)) in QUANTILES.iter().enumerate() {
                out.quantiles[q][c] = interpolate(n as usize, *p, order);
            }
        }
        out
    }

    /// Statistics of several parts combined the way LeRobot combines episodes
    /// (`aggregate_feature_stats`): exact min, max, mean and std, count-weighted quantiles.
    pub fn aggregate(parts: &[FeatureStats]) -> Option<Self> {
        let first = parts.first()?;
        let dim = first.min.len();
        let total: u64 = parts.iter().map(|p| p.count).sum();
        let mut out = Self::empty(first.shape, dim, total);
        if total == 0 {
            return Some(out);
        }
        for d in 0..dim {
            let w = |p: &FeatureStats| p.count as f64 / total as f64;
            let mean: f64 = parts.iter().map(|p| p.mean[d] * w(p)).sum();
            let var: f64 = parts
                .iter()
                .map(|p| (p.std[d].powi(2) + (p.mean[d] - mean).powi(2)) * w(p))
                .sum();
            out.min[d] = parts.iter().map(|p| p.min[d]).fold(f64::INFINITY, f64::min);
            out.max[d] = parts
                .iter()
                .map(|p| p.max[d])
                .fold(f64::NEG_INFINITY, f64::max);
            out.mean[d] = mean;
            out.std[d] = var.sqrt();
            for q in 0..QUANTILES.len() {
                out.quantiles[q][d] = parts.iter().map(|p| p.quantiles[q][d] * w(p)).sum();
            }
        }
        Some(out)
    }

    fn empty(shape: StatsShape, dim: usize, count: u64) -> Self {
        Self {
            shape,
            min: vec![0.0; dim],
            max: vec![0.0; dim],
            mean: vec![0.0; dim],
            std: vec![0.0; dim],
            quantiles: std::array::from_fn(|_| vec![0.0; dim]),
            count,
        }
    }

    /// The named statistics in LeRobot's order: min, max, mean, std, then the quantiles
    /// (`count` apart, see [`FeatureStats::count`]).
    pub fn named(&self) -> Vec<(&'static str, &[f64])> {
        let mut out = vec![
            ("min", self.min.as_slice()),
            ("max", self.max.as_slice()),
            ("mean", self.mean.as_slice()),
            ("std", self.std.as_slice()),
        ];
        for (q, (key, _)) in QUANTILES.iter().enumerate() {
            out.push((key, self.quantiles[q].as_slice()));
        }
        out
    }

    /// A statistic shaped for JSON: a list, or `[[[v]], …]` per channel.
    pub fn shaped(&self, values: &[f64]) -> Value {
        match self.shape {
            StatsShape::Vector => json!(values),
            StatsShape::Channels => Value::Array(values.iter().map(|v| json!([[v]])).collect()),
        }
    }

    /// The `meta/stats.json` entry of this feature.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for (key, values) in self.named() {
            m.insert(key.to_string(), self.shaped(values));
        }
        m.insert("count".into(), json!([self.count]));
        Value::Object(m)
    }

    /// Back from a `meta/stats.json` entry written by [`FeatureStats::to_json`].
    pub fn from_json(v: &Value, shape: StatsShape) -> Option<Self> {
        let flat = |key: &str| -> Option<Vec<f64>> {
            let arr = v.get(key)?.as_array()?;
            arr.iter()
                .map(|x| match shape {
                    StatsShape::Vector => x.as_f64(),
                    StatsShape::Channels => x.get(0)?.get(0)?.as_f64(),
                })
                .collect()
        };
        Some(Self {
            shape,
            min: flat("min")?,
            max: flat("max")?,
            mean: flat("mean")?,
            std: flat("std")?,
            quantiles: [
                flat("q01")?,
                flat("q10")?,
                flat("q50")?,
                flat("q90")?,
                flat("q99")?,
            ],
            count: v.get("count")?.get(0)?.as_u64()?,
        })
    }
}

/// The `p` quantile of `n` sorted values read through `at(k)` (the k-th smallest), linear
/// between order statistics as numpy's default method.
fn interpolate(n: usize, p: f64, at: impl Fn(usize) -> f64) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let h = (n - 1) as f64 * p;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let (a, b) = (at(lo), at(hi));
    a + (h - lo as f64) * (b - a)
}

/// Per-channel histograms of integer pixel values.
#[derive(Clone, Debug)]
pub struct ChannelHistogram {
    /// `bins[c][v]`: pixels of channel `c` with value `v`.
    pub bins: Vec<Vec<u64>>,
    /// What a value `v` stands for: `v * scale` (1/255 for colour, 1 for millimetres).
    pub scale: f64,
    /// Frames added.
    pub frames: u64,
}

impl ChannelHistogram {
    /// Colour: three channels of 256 values, scaled to [0, 1].
    pub fn rgb() -> Self {
        Self::new(3, 256, 1.0 / 255.0)
    }

    /// Depth: one channel of 65536 values in millimetres.
    pub fn depth_mm() -> Self {
        Self::new(1, 65536, 1.0)
    }

    /// Empty histograms for `channels` channels of `levels` values each.
    pub fn new(channels: usize, levels: usize, scale: f64) -> Self {
        Self {
            bins: vec![vec![0; levels]; channels],
            scale,
            frames: 0,
        }
    }

    /// Adds one depth frame.
    pub fn add_depth(&mut self, mm: &[u16]) {
        for &v in mm {
            self.bins[0][v as usize] += 1;
        }
        self.frames += 1;
    }

    /// Adds one RGB8 frame.
    pub fn add_rgb(&mut self, rgb: &[u8]) {
        for px in rgb.chunks_exact(3) {
            for (c, &v) in px.iter().enumerate() {
                self.bins[c][v as usize] += 1;
            }
        }
        self.frames += 1;
    }

    /// Adds `other`'s counts.
    pub fn merge(&mut self, other: &ChannelHistogram) {
        for (a, b) in self.bins.iter_mut().zip(&other.bins) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        self.frames += other.frames;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        // numpy.quantile([1, 2, 3, 4], [0.01, 0.1, 0.5, 0.9, 0.99]) = 1.03, 1.3, 2.5, 3.7, 3.97
        let s = FeatureStats::of_vectors(&[4.0, 1.0, 3.0, 2.0], 1);
        let q: Vec<f64> = s.quantiles.iter().map(|q| q[0]).collect();
        for (a, b) in q.iter().zip([1.03, 1.3, 2.5, 3.7, 3.97]) {
            assert!((a - b).abs() < 1e-12, "{q:?}");
        }
        assert_eq!((s.min[0], s.max[0], s.mean[0]), (1.0, 4.0, 2.5));
        assert!((s.std[0] - 1.25f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn histogram_stats_equal_the_exact_ones() {
        let values: Vec<u8> = (0..300u32).map(|i| ((i * 37) % 251) as u8).collect();
        let mut h = ChannelHistogram::new(1, 256, 1.0 / 255.0);
        for &v in &values {
            h.bins[0][v as usize] += 1;
        }
        let a = FeatureStats::of_histogram(&h);
        let as_f: Vec<f64> = values.iter().map(|&v| f64::from(v) / 255.0).collect();
        let b = FeatureStats::of_vectors(&as_f, 1);
        for ((_, x), (_, y)) in a.named().iter().zip(b.named().iter()) {
            assert!((x[0] - y[0]).abs() < 1e-12, "{x:?} vs {y:?}");
        }
    }

    #[test]
    fn aggregating_two_halves_gives_the_whole_mean_and_std() {
        let all: Vec<f64> = (0..20).map(|i| f64::from(i).powf(1.5)).collect();
        let whole = FeatureStats::of_vectors(&all, 1);
        let parts = [
            FeatureStats::of_vectors(&all[..7], 1),
            FeatureStats::of_vectors(&all[7..], 1),
        ];
        let agg = FeatureStats::aggregate(&parts).unwrap();
        assert_eq!(agg.count, 20);
        for (a, b) in [(agg.mean[0], whole.mean[0]), (agg.std[0], whole.std[0])] {
            assert!((a - b).abs() < 1e-9);
        }
        assert_eq!((agg.min[0], agg.max[0]), (whole.min[0], whole.max[0]));
    }

    #[test]
    fn json_round_trip_keeps_channel_shapes() {
        let mut h = ChannelHistogram::rgb();
        h.add_rgb(&[0, 128, 255, 10, 20, 30]);
        let s = FeatureStats::of_histogram(&h);
        let j = s.to_json();
        assert_eq!(j["min"].as_array().unwrap().len(), 3);
        assert!(j["min"][2][0][0].as_f64().is_some());
        assert_eq!(FeatureStats::from_json(&j, StatsShape::Channels), Some(s));
    }
}
