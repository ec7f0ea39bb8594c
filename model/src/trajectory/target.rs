//! The trajectory denoiser's training target: where the front view's anchors went.

/// Future 3D tracks of the front view's `G×G` anchors (row-major, as `lifting::lift_anchors`
/// lists them), as per-step metric increments in the base frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackTarget {
    /// Anchors `N = G²`.
    pub anchors: usize,
    /// Future steps `H`.
    pub horizon: usize,
    /// `Δq_i^(t) = q_i^(t) − q_i^(t−1)` (with `q_i^(0)` the lifted anchor), `N·H` entries,
    /// anchor-major: entry `i·H + t`.
    pub increments: Vec<[f32; 3]>,
    /// Validity `m_{i,t}` (1 valid, 0 excluded: invalid depth at `t`, a point on no tracked
    /// body, or a pseudo-label that is occluded or below the confidence threshold), `N·H`.
    pub mask: Vec<f32>,
}

impl TrackTarget {
    /// Tracks that teach nothing: every entry masked (a front frame without valid depth,
    /// whose anchors have no 3D position to track).
    pub fn masked(anchors: usize, horizon: usize) -> Self {
        Self {
            anchors,
            horizon,
            increments: vec![[0.0; 3]; anchors * horizon],
            mask: vec![0.0; anchors * horizon],
        }
    }

    /// Checks the buffer sizes and that every valid increment is finite.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.anchors * self.horizon;
        if self.increments.len() != n || self.mask.len() != n {
            return Err(format!(
                "tracks hold {} increments and {} mask entries, expected {} anchors × {} steps = {n}",
                self.increments.len(),
                self.mask.len(),
                self.anchors,
                self.horizon
            ));
        }
        if let Some(i) = self
            .increments
            .iter()
            .zip(&self.mask)
            .position(|(d, &m)| m > 0.0 && d.iter().any(|v| !v.is_finite()))
        {
            return Err(format!(
                "track increment {} of anchor {} is not finite",
                i % self.horizon,
                i / self.horizon
            ));
        }
        Ok(())
    }

    /// Number of valid entries.
    pub fn valid_count(&self) -> usize {
        self.mask.iter().filter(|&&m| m > 0.0).count()
    }
}
