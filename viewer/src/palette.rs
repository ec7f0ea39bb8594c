//! Colours of the debugger: future time along a trajectory, feature norms, gripper state.

/// Viridis-like colour of `t` in [0, 1] (dark purple → teal → yellow), interpolated between
/// five stops of the viridis map.
pub fn viridis(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    std::array::from_fn(|c| (STOPS[i][c] + f * (STOPS[i + 1][c] - STOPS[i][c])).round() as u8)
}

/// Colour of future step `k` of `h` (step 0 = now).
pub fn future_step(k: usize, h: usize) -> [u8; 3] {
    viridis(k as f32 / h.max(1) as f32)
}

/// Gripper openness as a colour: red closed → green open.
pub fn gripper(open: f64) -> [u8; 3] {
    let o = open.clamp(0.0, 1.0) as f32;
    [(230.0 * (1.0 - o)) as u8 + 20, (200.0 * o) as u8 + 30, 40]
}

#[cfg(test)]
mod tests {
    #[test]
    fn viridis_hits_its_end_stops() {
        assert_eq!(super::viridis(0.0), [68, 1, 84]);
        assert_eq!(super::viridis(1.0), [253, 231, 37]);
        assert_eq!(super::viridis(0.5), [33, 145, 140]);
        assert_eq!(super::future_step(15, 15), [253, 231, 37]);
    }
}
