//! A register-tiled GEMM for the small products inside attention kernels (a window's 144×32
//! queries against its 144 keys), where a BLAS call costs more than the product and a loop of
//! axpys is bound by loads and stores.
//!
//! Each 4×16 tile of the output is accumulated in registers over the whole inner dimension.
//! The crate is built for baseline x86-64 (SSE2); on a CPU with AVX2 and FMA the same kernel is
//! compiled for them and chosen at run time.

/// Rows of an output tile: `m` must be a multiple of it.
pub const TILE_ROWS: usize = 4;
/// Columns of an output tile: `n` must be a multiple of it.
pub const TILE_COLS: usize = 16;

/// `c (m×n) = a (m×k) · b (k×n)`, all row-major and contiguous, `m` a multiple of
/// [`TILE_ROWS`] and `n` of [`TILE_COLS`] (pad with zeros).
///
/// # Panics
/// When the slices or the dimensions do not match those constraints (a caller's bug).
pub fn tile_gemm(a: &[f32], b: &[f32], c: &mut [f32], (m, k, n): (usize, usize, usize)) {
    assert!(
        m.is_multiple_of(TILE_ROWS)
            && n.is_multiple_of(TILE_COLS)
            && a.len() == m * k
            && b.len() == k * n
            && c.len() == m * n,
        "tile_gemm: ({m}×{k})·({k}×{n}) with buffers of {}, {}, {}",
        a.len(),
        b.len(),
        c.len()
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA (checked just above), which is all the
        // `target_feature` function requires.
        unsafe { tile_gemm_avx2_fma(a, b, c, (m, k, n)) };
        return;
    }
    kernel(a, b, c, (m, k, n));
}

/// The same tiles with AVX2 registers: a tile row is two 8-lane accumulators, the four rows
/// eight, each updated by a fused multiply-add of the broadcast `a` element and the `b` row.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn tile_gemm_avx2_fma(a: &[f32], b: &[f32], c: &mut [f32], (m, k, n): (usize, usize, usize)) {
    use std::arch::x86_64::{
        __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_setzero_ps,
        _mm256_storeu_ps,
    };
    for i0 in (0..m).step_by(TILE_ROWS) {
        let rows: [&[f32]; TILE_ROWS] = std::array::from_fn(|r| &a[(i0 + r) * k..(i0 + r + 1) * k]);
        for j0 in (0..n).step_by(TILE_COLS) {
            let mut acc: [__m256; 2 * TILE_ROWS] = [_mm256_setzero_ps(); 2 * TILE_ROWS];
            for d in 0..k {
                let brow = &b[d * n + j0..d * n + j0 + TILE_COLS];
                // SAFETY: `brow` holds 16 f32s, read as two unaligned runs of 8.
                let (b0, b1) = unsafe {
                    (
                        _mm256_loadu_ps(brow.as_ptr()),
                        _mm256_loadu_ps(brow.as_ptr().add(8)),
                    )
                };
                for (r, row) in rows.iter().enumerate() {
                    let av = _mm256_set1_ps(row[d]);
                    acc[2 * r] = _mm256_fmadd_ps(av, b0, acc[2 * r]);
                    acc[2 * r + 1] = _mm256_fmadd_ps(av, b1, acc[2 * r + 1]);
                }
            }
            for r in 0..TILE_ROWS {
                let out = &mut c[(i0 + r) * n + j0..(i0 + r) * n + j0 + TILE_COLS];
                // SAFETY: `out` holds 16 f32s, written as two unaligned runs of 8.
                unsafe {
                    _mm256_storeu_ps(out.as_mut_ptr(), acc[2 * r]);
                    _mm256_storeu_ps(out.as_mut_ptr().add(8), acc[2 * r + 1]);
                }
            }
        }
    }
}

/// The tiled product in plain Rust, for CPUs without AVX2 and FMA.
fn kernel(a: &[f32], b: &[f32], c: &mut [f32], (m, k, n): (usize, usize, usize)) {
    for i0 in (0..m).step_by(TILE_ROWS) {
        let rows = &a[i0 * k..(i0 + TILE_ROWS) * k];
        for j0 in (0..n).step_by(TILE_COLS) {
            let mut acc = [[0f32; TILE_COLS]; TILE_ROWS];
            for d in 0..k {
                let brow = &b[d * n + j0..d * n + j0 + TILE_COLS];
                for (r, acc) in acc.iter_mut().enumerate() {
                    let av = rows[r * k + d];
                    for (acc, &bv) in acc.iter_mut().zip(brow) {
                        *acc += av * bv;
                    }
                }
            }
            for (r, acc) in acc.iter().enumerate() {
                c[(i0 + r) * n + j0..][..TILE_COLS].copy_from_slice(acc);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize)) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k)
                    .map(|d| a[i * k + d] as f64 * b[d * n + j] as f64)
                    .sum::<f64>() as f32;
            }
        }
        c
    }

    /// Both compiled kernels equal the textbook product, over shapes of one and several tiles
    /// and an inner dimension of 1.
    #[test]
    fn the_tiled_product_equals_the_textbook_one() {
        for (m, k, n) in [(4, 1, 16), (8, 32, 48), (148, 16, 160), (12, 7, 32)] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 53 % 97) as f32 - 48.0) / 30.0)
                .collect();
            let want = naive(&a, &b, (m, k, n));
            let mut got = vec![f32::NAN; m * n];
            tile_gemm(&a, &b, &mut got, (m, k, n));
            let mut generic = vec![f32::NAN; m * n];
            kernel(&a, &b, &mut generic, (m, k, n));
            for (g, w) in got.iter().zip(&want).chain(generic.iter().zip(&want)) {
                assert!(
                    (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
                    "{m}×{k}×{n}: {g} against {w}"
                );
            }
        }
    }

    #[test]
    #[should_panic(expected = "tile_gemm")]
    fn a_row_count_off_the_tile_is_refused() {
        tile_gemm(
            &[0.0; 3 * 2],
            &[0.0; 2 * 16],
            &mut [0.0; 3 * 16],
            (3, 2, 16),
        );
    }
}
