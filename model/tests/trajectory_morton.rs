//! Morton codes, sorting permutations and (shifted) window partitions.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_model::morton::{
    AxisOrder, WindowPartition, inverse_permutation, morton_code, morton_codes,
    normalise_unit_cube, quantise, sort_permutation,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Bit-by-bit reference: bit `i` of the first axis goes to `3i+2`, second `3i+1`, third `3i`.
fn reference(q: [u32; 3], order: AxisOrder, bits: u32) -> u64 {
    let (a, b, c) = match order {
        AxisOrder::Xyz => (q[0], q[1], q[2]),
        AxisOrder::Yxz => (q[1], q[0], q[2]),
    };
    let mut code = 0u64;
    for i in 0..bits {
        code |= (((a >> i) & 1) as u64) << (3 * i + 2);
        code |= (((b >> i) & 1) as u64) << (3 * i + 1);
        code |= (((c >> i) & 1) as u64) << (3 * i);
    }
    code
}

#[test]
fn morton_codes_match_the_bitwise_reference() {
    assert_eq!(morton_code([1, 0, 0], AxisOrder::Xyz), 4);
    assert_eq!(morton_code([0, 1, 0], AxisOrder::Xyz), 2);
    assert_eq!(morton_code([0, 0, 1], AxisOrder::Xyz), 1);
    assert_eq!(morton_code([1, 0, 0], AxisOrder::Yxz), 2);
    assert_eq!(morton_code([3, 5, 6], AxisOrder::Xyz), 238);
    assert_eq!(morton_code([5, 3, 6], AxisOrder::Yxz), 238);
    let max = (1u32 << 21) - 1;
    assert_eq!(morton_code([max; 3], AxisOrder::Xyz), (1u64 << 63) - 1);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..1000 {
        let q = [0; 3].map(|_: u32| rng.random_range(0..=max));
        for order in [AxisOrder::Xyz, AxisOrder::Yxz] {
            assert_eq!(morton_code(q, order), reference(q, order, 21), "{q:?}");
        }
    }
}

#[test]
fn normalisation_and_quantisation() {
    let pts = [[1.0, -2.0, 5.0], [3.0, 2.0, 5.0], [2.0, 0.0, 5.0]];
    let unit = normalise_unit_cube(&pts);
    assert_eq!(
        unit,
        vec![[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.5, 0.5, 0.0]]
    );
    assert_eq!(quantise([0.0, 0.5, 1.0], 2), [0, 2, 3]);
    assert_eq!(quantise([0.2499, 0.25, f32::NAN], 2), [0, 1, 0]);
    // Codes of the three points at 2 bits: (0,0,0) → 0, (3,3,0) → 0b110110, (2,2,0) → 0b110000.
    assert_eq!(morton_codes(&pts, 2, AxisOrder::Xyz), vec![0, 54, 48]);
}

#[test]
fn permutation_sorts_and_inverse_restores_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let pts: Vec<[f32; 3]> = (0..400)
        .map(|_| [0; 3].map(|_: u8| rng.random_range(-0.5f32..0.5)))
        .collect();
    for order in [AxisOrder::Xyz, AxisOrder::Yxz] {
        let codes = morton_codes(&pts, 10, order);
        let perm = sort_permutation(&codes);
        assert!(perm.windows(2).all(|w| codes[w[0]] <= codes[w[1]]));
        let inv = inverse_permutation(&perm);
        for i in 0..400 {
            assert_eq!(perm[inv[i]], i);
            assert_eq!(inv[perm[i]], i);
        }
    }
    // The two orders serialise differently.
    let a = sort_permutation(&morton_codes(&pts, 10, AxisOrder::Xyz));
    let b = sort_permutation(&morton_codes(&pts, 10, AxisOrder::Yxz));
    assert_ne!(a, b);
}

fn covers_each_anchor_once(part: &WindowPartition, n: usize) {
    let mut seen = vec![0; n];
    for s in part.slots.iter().flatten() {
        seen[*s] += 1;
    }
    assert!(seen.iter().all(|&c| c == 1), "{seen:?}");
    for (a, &slot) in part.slot_of.iter().enumerate() {
        assert_eq!(part.slots[slot], Some(a));
    }
}

#[test]
fn windows_cover_every_anchor_once_and_shift_moves_boundaries() {
    let perm: Vec<usize> = vec![7, 2, 9, 0, 4, 1, 8, 3, 6, 5];
    let plain = WindowPartition::new(&perm, 4, 0);
    assert_eq!(plain.num_windows(), 3);
    covers_each_anchor_once(&plain, 10);
    assert_eq!(&plain.slots[..4], &[Some(7), Some(2), Some(9), Some(0)]);
    assert_eq!(&plain.slots[8..], &[Some(6), Some(5), None, None]);
    assert!(!plain.is_dense());
    assert!(!plain.allowed(8, 10), "padding keys are masked");
    assert!(plain.allowed(8, 9));

    let shifted = WindowPartition::new(&perm, 4, 2);
    covers_each_anchor_once(&shifted, 10);
    // Rolled by two: the first window starts at curve position 2.
    assert_eq!(&shifted.slots[..4], &[Some(9), Some(0), Some(4), Some(1)]);
    // Curve positions 3 and 4 (anchors 0 and 4) were split by the plain windows, now joined.
    assert_ne!(plain.slot_of[0] / 4, plain.slot_of[4] / 4);
    assert_eq!(shifted.slot_of[0] / 4, shifted.slot_of[4] / 4);
    // The wrapped head (anchors 7, 2) shares the last window with the tail but not attention.
    assert_eq!(&shifted.slots[8..], &[Some(7), Some(2), None, None]);
    let last = WindowPartition::new(&[0, 1, 2, 3, 4, 5, 6, 7], 4, 2);
    assert_eq!(&last.slots[4..], &[Some(6), Some(7), Some(0), Some(1)]);
    assert!(last.allowed(4, 5) && last.allowed(6, 7));
    assert!(!last.allowed(4, 6) && !last.allowed(7, 5));

    let dense = WindowPartition::new(&[3, 1, 0, 2, 5, 4, 7, 6], 4, 0);
    assert!(dense.is_dense());
    covers_each_anchor_once(&dense, 8);
}
