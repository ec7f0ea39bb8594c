//! Filling one screen-space triangle into the z-buffer, colour and body-id buffers.
//!
//! Vertices are snapped to fixed point ([`SUBPIXEL`] steps per pixel) and coverage is decided
//! with exact integer edge functions at pixel centres (pixel `(u, v)` is covered when the point
//! `(u, v)` is inside), with the top-left rule for pixels exactly on an edge: triangles sharing
//! an edge neither leave a crack nor cover a pixel twice. Each row's covered span is solved
//! from the edge functions directly (no per-pixel inside test), so long thin triangles cost
//! only their rows.

/// Fixed-point steps per pixel for snapped vertex coordinates.
pub const SUBPIXEL: i64 = 256;

/// Inverse depth `1 / z` as an affine function of pixel coordinates over one triangle:
/// `a * u + b * v + c`, clamped to `[iz_min, iz_max]` (the range over the triangle's vertices),
/// which keeps values at snapped edge pixels from running away on nearly edge-on triangles.
#[derive(Clone, Copy, Debug)]
pub struct DepthPlane {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub iz_min: f64,
    pub iz_max: f64,
}

/// The buffers one frame is drawn into, all row-major `width * height` pixels.
pub struct Target<'a> {
    pub width: usize,
    pub height: usize,
    /// Inverse depth `1 / z` of the nearest surface so far (0 = nothing).
    pub inv_depth: &'a mut [f32],
    /// RGB8.
    pub color: &'a mut [u8],
    pub body_id: &'a mut [u16],
}

/// What a covered pixel receives when the triangle is nearest.
#[derive(Clone, Copy, Debug)]
pub struct Fragment {
    pub color: [u8; 3],
    pub body_id: u16,
}

fn floor_div(a: i64, b: i64) -> i64 {
    a.div_euclid(b)
}

fn ceil_div(a: i64, b: i64) -> i64 {
    -(-a).div_euclid(b)
}

/// Draws the triangle with fixed-point vertices `xy` (pixel × [`SUBPIXEL`]) of either winding,
/// keeping a pixel only where it is nearer than what the buffer holds (strictly: on exact ties
/// the earlier triangle stays).
pub fn fill_triangle(
    target: &mut Target<'_>,
    xy: [[i64; 2]; 3],
    plane: &DepthPlane,
    frag: Fragment,
) {
    let [p0, mut p1, mut p2] = xy;
    let area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p1[1] - p0[1]) * (p2[0] - p0[0]);
    if area == 0 {
        return;
    }
    if area < 0 {
        std::mem::swap(&mut p1, &mut p2);
    }
    let (w, h) = (target.width as i64, target.height as i64);
    let xmin = p0[0].min(p1[0]).min(p2[0]);
    let xmax = p0[0].max(p1[0]).max(p2[0]);
    let ymin = p0[1].min(p1[1]).min(p2[1]);
    let ymax = p0[1].max(p1[1]).max(p2[1]);
    let u_lo = ceil_div(xmin, SUBPIXEL).max(0);
    let u_hi = floor_div(xmax, SUBPIXEL).min(w - 1);
    let v_lo = ceil_div(ymin, SUBPIXEL).max(0);
    let v_hi = floor_div(ymax, SUBPIXEL).min(h - 1);
    if u_lo > u_hi || v_lo > v_hi {
        return;
    }
    // Edge a→b: E(P) = dx (Py - ay) - dy (Px - ax) ≥ 0 inside (positive area). Pixels with
    // E = 0 belong to the triangle only on "top-left" edges (dy < 0, or dy = 0 and dx > 0);
    // a shared edge runs the other way in the neighbour, so exactly one of them takes it.
    struct Edge {
        /// E at (u = 0, current row).
        e_row: i64,
        /// E change per row.
        step_v: i64,
        /// E change per pixel to the right.
        step_u: i64,
        /// Smallest E that counts as inside (0 or 1).
        threshold: i64,
    }
    let edge = |a: [i64; 2], b: [i64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let top_left = dy < 0 || (dy == 0 && dx > 0);
        Edge {
            e_row: dx * (v_lo * SUBPIXEL - a[1]) + dy * a[0],
            step_v: dx * SUBPIXEL,
            step_u: -dy * SUBPIXEL,
            threshold: if top_left { 0 } else { 1 },
        }
    };
    let mut edges = [edge(p0, p1), edge(p1, p2), edge(p2, p0)];
    let [r, g, b] = frag.color;
    let width = target.width;
    for v in v_lo..=v_hi {
        let (mut lo, mut hi) = (u_lo, u_hi);
        for e in &edges {
            // Solve e_row + step_u * u ≥ threshold for integer u.
            if e.step_u > 0 {
                lo = lo.max(first_inside(e.threshold - e.e_row, e.step_u));
            } else if e.step_u < 0 {
                hi = hi.min(last_inside(e.e_row - e.threshold, -e.step_u));
            } else if e.e_row < e.threshold {
                hi = lo - 1;
            }
        }
        for e in &mut edges {
            // Bounded far below i64::MAX by the guard band; wrapping skips overflow checks.
            e.e_row = e.e_row.wrapping_add(e.step_v);
        }
        if lo > hi {
            continue;
        }
        let (lo, hi) = (lo as usize, hi as usize);
        let start = v as usize * width + lo;
        let len = hi - lo + 1;
        let mut iz_u = plane.a * lo as f64 + plane.b * v as f64 + plane.c;
        let depth = &mut target.inv_depth[start..start + len];
        let ids = &mut target.body_id[start..start + len];
        let colors = &mut target.color[3 * start..3 * (start + len)];
        for ((z, id), c) in depth
            .iter_mut()
            .zip(ids.iter_mut())
            .zip(colors.chunks_exact_mut(3))
        {
            let iz = iz_u.clamp(plane.iz_min, plane.iz_max) as f32;
            iz_u += plane.a;
            if iz > *z {
                *z = iz;
                *id = frag.body_id;
                c[0] = r;
                c[1] = g;
                c[2] = b;
            }
        }
    }
}

/// Smallest integer `u` with `k u ≥ a` for `k > 0` (`⌈a / k⌉`): a floating-point estimate
/// corrected with exact integer checks, cheaper than an `i64` division per row.
#[inline]
fn first_inside(a: i64, k: i64) -> i64 {
    let mut u = (a as f64 / k as f64) as i64;
    while k.wrapping_mul(u) < a {
        u += 1;
    }
    while k.wrapping_mul(u - 1) >= a {
        u -= 1;
    }
    u
}

/// Largest integer `u` with `k u ≤ a` for `k > 0` (`⌊a / k⌋`), like [`first_inside`].
#[inline]
fn last_inside(a: i64, k: i64) -> i64 {
    let mut u = (a as f64 / k as f64) as i64;
    while k.wrapping_mul(u) > a {
        u -= 1;
    }
    while k.wrapping_mul(u + 1) <= a {
        u += 1;
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Draws each triangle into fresh buffers and counts, per pixel, how many covered it.
    fn coverage_counts(width: usize, height: usize, tris: &[[[i64; 2]; 3]]) -> Vec<u32> {
        let mut counts = vec![0u32; width * height];
        let plane = DepthPlane {
            a: 0.0,
            b: 0.0,
            c: 1.0,
            iz_min: 1.0,
            iz_max: 1.0,
        };
        for tri in tris {
            let (mut z, mut color, mut id) = (
                vec![0.0f32; width * height],
                vec![0u8; 3 * width * height],
                vec![0u16; width * height],
            );
            let mut target = Target {
                width,
                height,
                inv_depth: &mut z,
                color: &mut color,
                body_id: &mut id,
            };
            let frag = Fragment {
                color: [1, 2, 3],
                body_id: 1,
            };
            fill_triangle(&mut target, *tri, &plane, frag);
            for (c, &i) in counts.iter_mut().zip(&id) {
                *c += u32::from(i);
            }
        }
        counts
    }

    #[test]
    fn a_random_triangulated_square_covers_every_pixel_exactly_once() {
        // A grid over a 40×30 px image, larger than it, with randomly jittered inner vertices
        // (some exactly on pixel centres, so edges pass through sample points), each cell
        // split along a random diagonal and wound either way.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (w, h) = (40usize, 30usize);
        let n = 8;
        let mut grid = vec![[0i64; 2]; (n + 1) * (n + 1)];
        for j in 0..=n {
            for i in 0..=n {
                let x = -SUBPIXEL * 3 + (46 * SUBPIXEL * i as i64) / n as i64;
                let y = -SUBPIXEL * 3 + (36 * SUBPIXEL * j as i64) / n as i64;
                let inner = i > 0 && i < n && j > 0 && j < n;
                let (jx, jy) = if inner && rng.random_bool(0.5) {
                    (
                        rng.random_range(-SUBPIXEL..SUBPIXEL),
                        rng.random_range(-SUBPIXEL..SUBPIXEL),
                    )
                } else {
                    (0, 0)
                };
                let mut snap = |c: i64| {
                    if inner && rng.random_bool(0.3) {
                        c - c % SUBPIXEL
                    } else {
                        c
                    }
                };
                grid[j * (n + 1) + i] = [snap(x + jx), snap(y + jy)];
            }
        }
        let mut tris = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let a = grid[j * (n + 1) + i];
                let b = grid[j * (n + 1) + i + 1];
                let c = grid[(j + 1) * (n + 1) + i + 1];
                let d = grid[(j + 1) * (n + 1) + i];
                let pair = if rng.random_bool(0.5) {
                    [[a, b, c], [a, c, d]]
                } else {
                    [[a, b, d], [b, c, d]]
                };
                for t in pair {
                    tris.push(if rng.random_bool(0.5) {
                        t
                    } else {
                        [t[0], t[2], t[1]]
                    });
                }
            }
        }
        let counts = coverage_counts(w, h, &tris);
        assert!(counts.iter().all(|&c| c == 1), "counts {counts:?}");
    }

    #[test]
    fn fan_with_edges_through_pixel_centres_covers_each_pixel_once() {
        // 16 triangles around the pixel centre (10, 10), all vertices on pixel centres, so
        // every edge passes exactly through sample points, including the shared centre.
        let s = SUBPIXEL;
        let c = [10 * s, 10 * s];
        let ring: Vec<[i64; 2]> = (0..16)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 16.0;
                [
                    ((10.0 + 8.0 * a.cos()).round() as i64) * s,
                    ((10.0 + 8.0 * a.sin()).round() as i64) * s,
                ]
            })
            .collect();
        let tris: Vec<_> = (0..16).map(|k| [c, ring[k], ring[(k + 1) % 16]]).collect();
        let counts = coverage_counts(21, 21, &tris);
        assert!(counts.iter().all(|&n| n <= 1), "a pixel was covered twice");
        assert_eq!(counts[10 * 21 + 10], 1, "the shared centre vertex was lost");
        // Interior of the polygon (well inside the ring) is fully covered.
        for v in 5..16 {
            for u in 5..16 {
                assert_eq!(counts[v * 21 + u], 1, "pixel ({u},{v})");
            }
        }
    }

    #[test]
    fn exact_division_helpers_match_integer_floor_and_ceil() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..10_000 {
            let a = rng.random_range(-1_i64 << 40..1_i64 << 40);
            let k = rng.random_range(1..1_i64 << 22);
            assert_eq!(first_inside(a, k), ceil_div(a, k), "ceil {a}/{k}");
            assert_eq!(last_inside(a, k), floor_div(a, k), "floor {a}/{k}");
        }
    }
}
