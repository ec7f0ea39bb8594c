//! 3D Morton (Z-order) serialisation of anchors for the decoder's window attention.
//!
//! Anchors are normalised per axis to the unit cube, quantised to `d_q` bits per axis and
//! given a Morton code by interleaving the bits; the first axis of the [`AxisOrder`] is the most
//! significant bit of each 3-bit group. Sorting by code gives the permutation `π`
//! (`π[j]` = anchor at curve position `j`) and its inverse `π⁻¹`. Windows are `P` consecutive
//! curve positions; the Swin-style shifted variant rolls the curve by `P/2` first, and the one
//! window that wraps around keeps its tail and head segments apart (as Swin's attention mask).

/// Axis order of the Morton interleaving.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxisOrder {
    /// Canonical `(x, y, z)`.
    Xyz,
    /// Axis-permuted `(y, x, z)`.
    Yxz,
}

/// Largest supported bit depth per axis (3·21 = 63 bits fit a `u64`).
pub const MAX_BITS: u32 = 21;

/// Per-axis min–max normalisation to `[0, 1]`: `q̂ = (q − min q)/(max q − min q)`.
///
/// An axis with zero extent maps to 0; non-finite coordinates map to 0.
pub fn normalise_unit_cube(points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            if p[a].is_finite() {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
    }
    points
        .iter()
        .map(|p| {
            let mut q = [0.0; 3];
            for a in 0..3 {
                let extent = hi[a] - lo[a];
                if p[a].is_finite() && extent > 0.0 {
                    q[a] = (p[a] - lo[a]) / extent;
                }
            }
            q
        })
        .collect()
}

/// Quantises a unit-cube point to integers in `[0, 2^bits − 1]` per axis.
pub fn quantise(p: [f32; 3], bits: u32) -> [u32; 3] {
    let bits = bits.clamp(1, MAX_BITS);
    let cells = (1u64 << bits) as f64;
    p.map(|c| {
        let c = if c.is_finite() { c as f64 } else { 0.0 };
        ((c.clamp(0.0, 1.0) * cells).floor()).min(cells - 1.0) as u32
    })
}

/// Spreads the low 21 bits of `v` so that bit `i` lands at bit `3i`.
fn spread3(v: u32) -> u64 {
    let mut x = (v as u64) & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f00000000ffff;
    x = (x | (x << 16)) & 0x1f0000ff0000ff;
    x = (x | (x << 8)) & 0x100f00f00f00f00f;
    x = (x | (x << 4)) & 0x10c30c30c30c30c3;
    x = (x | (x << 2)) & 0x1249249249249249;
    x
}

/// Morton code of quantised coordinates `[x, y, z]` in the given axis order.
pub fn morton_code(q: [u32; 3], order: AxisOrder) -> u64 {
    let (a, b, c) = match order {
        AxisOrder::Xyz => (q[0], q[1], q[2]),
        AxisOrder::Yxz => (q[1], q[0], q[2]),
    };
    (spread3(a) << 2) | (spread3(b) << 1) | spread3(c)
}

/// Morton codes of raw points: unit-cube normalisation, quantisation at `bits`, interleaving.
pub fn morton_codes(points: &[[f32; 3]], bits: u32, order: AxisOrder) -> Vec<u64> {
    normalise_unit_cube(points)
        .into_iter()
        .map(|p| morton_code(quantise(p, bits), order))
        .collect()
}

/// The sorting permutation `π` (stable: equal codes keep anchor order).
pub fn sort_permutation(codes: &[u64]) -> Vec<usize> {
    let mut perm: Vec<usize> = (0..codes.len()).collect();
    perm.sort_by_key(|&i| (codes[i], i));
    perm
}

/// The inverse permutation: `inv[perm[j]] = j`.
pub fn inverse_permutation(perm: &[usize]) -> Vec<usize> {
    let mut inv = vec![0; perm.len()];
    for (j, &i) in perm.iter().enumerate() {
        inv[i] = j;
    }
    inv
}

/// Partition of a serialised sequence into windows of `P` slots.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WindowPartition {
    /// Window size `P`.
    pub window: usize,
    /// Roll applied before partitioning (0 or `P/2`).
    pub shift: usize,
    /// Anchor at each slot (`num_windows·P` slots); `None` marks padding.
    pub slots: Vec<Option<usize>>,
    /// Segment of each slot: 1 for the curve head that wrapped around after a shift, else 0.
    pub segment: Vec<u8>,
    /// Slot of each anchor (inverse of `slots`).
    pub slot_of: Vec<usize>,
}

impl WindowPartition {
    /// Partitions the curve order `perm` into windows of `window` slots, rolled by `shift`.
    pub fn new(perm: &[usize], window: usize, shift: usize) -> Self {
        let n = perm.len();
        let window = window.max(1);
        let num_windows = n.div_ceil(window).max(1);
        let shift = if n == 0 { 0 } else { shift % n };
        let mut slots = vec![None; num_windows * window];
        let mut segment = vec![0u8; num_windows * window];
        let mut slot_of = vec![0; n];
        for j in 0..n {
            let anchor = perm[(j + shift) % n];
            slots[j] = Some(anchor);
            segment[j] = (j + shift >= n) as u8;
            slot_of[anchor] = j;
        }
        Self {
            window,
            shift,
            slots,
            segment,
            slot_of,
        }
    }

    /// Number of windows.
    pub fn num_windows(&self) -> usize {
        self.slots.len() / self.window
    }

    /// Whether the query in slot `q` may attend to the key in slot `k` of the same window.
    pub fn allowed(&self, q: usize, k: usize) -> bool {
        self.slots[k].is_some() && self.segment[q] == self.segment[k]
    }

    /// Whether every window is full and unsegmented (no attention mask needed).
    pub fn is_dense(&self) -> bool {
        self.slots.iter().all(Option::is_some) && self.segment.iter().all(|&s| s == 0)
    }
}
