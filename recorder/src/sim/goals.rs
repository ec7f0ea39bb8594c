//! Goal geometry shared by the scripted experts and the tasks' success predicates: where
//! the rank-by-colour bottles and the place-in-triangle bottles go.

/// Rank-by-color goal slots: pink, green, blue from left (+y) to right as the wrist camera
/// sees them, in a row in front of the initial one.
pub fn rank_slots() -> [(&'static str, [f64; 2]); 3] {
    [
        ("pink bottle", [0.42, 0.12]),
        ("green bottle", [0.42, 0.0]),
        ("blue bottle", [0.42, -0.12]),
    ]
}

/// Where the left and right bottles go for an anchor bottle at `anchor`.
pub fn triangle_targets(anchor: [f64; 2]) -> [[f64; 2]; 2] {
    [
        [anchor[0] + 0.11, anchor[1] + 0.065],
        [anchor[0] + 0.11, anchor[1] - 0.065],
    ]
}
