//! Learning-rate schedule: linear warm-up, then cosine decay to a floor.

use serde::{Deserialize, Serialize};

/// `lr(step)` for optimiser step `step` (0-based) of `total`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LrSchedule {
    /// Peak learning rate, reached at the end of the warm-up.
    pub peak: f64,
    /// Warm-up steps (linear from `peak / warmup` to `peak`).
    pub warmup: usize,
    /// Total optimiser steps of the run.
    pub total: usize,
    /// Final learning rate as a fraction of `peak`.
    pub floor: f64,
}

impl LrSchedule {
    /// The learning rate of step `step`.
    pub fn at(&self, step: usize) -> f64 {
        if step < self.warmup {
            return self.peak * (step + 1) as f64 / self.warmup as f64;
        }
        let span = self.total.saturating_sub(self.warmup).max(1);
        let progress = ((step - self.warmup) as f64 / span as f64).min(1.0);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        self.peak * (self.floor + (1.0 - self.floor) * cosine)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warms_up_linearly_then_decays_to_the_floor() {
        let s = LrSchedule {
            peak: 1e-3,
            warmup: 10,
            total: 110,
            floor: 0.1,
        };
        assert!((s.at(0) - 1e-4).abs() < 1e-12);
        assert!((s.at(9) - 1e-3).abs() < 1e-12);
        assert!((s.at(10) - 1e-3).abs() < 1e-12);
        assert!(
            (s.at(60) - 0.55e-3).abs() < 1e-12,
            "half way: mean of peak and floor"
        );
        assert!((s.at(110) - 1e-4).abs() < 1e-12);
        assert!(s.at(500) >= 1e-4 - 1e-12);
        let mut last = f64::INFINITY;
        for k in 10..=110 {
            assert!(s.at(k) <= last + 1e-15);
            last = s.at(k);
        }
    }
}
