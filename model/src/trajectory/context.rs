//! The conditioning context `C = ({c_i}, V_g, E)` plus the per-call geometry the decoder
//! needs (unit-cube anchors and Morton window plans).

use candle_core::{Result, Tensor};

use super::geometry::WindowPlan;
use crate::morton::AxisOrder;

/// Output of [`super::TrajectoryDenoiser::encode`], reused by every decoder evaluation.
#[derive(Clone, Debug)]
pub struct TrajectoryContext {
    /// Task-conditioned scene tokens `c_i`, `(B, N, C)`.
    pub scene_tokens: Tensor,
    /// Anchors `q⁽⁰⁾` in the base frame (uncentred), `(B, N, 3)`.
    pub anchors: Tensor,
    /// Global conditioning `[V_g; E]` projected to the hidden width, `(B, M, C)`.
    pub global_tokens: Tensor,
    /// Anchors normalised per axis to the unit cube `q̂`, `(B, N, 3)`.
    pub unit_anchors: Tensor,
    /// Morton window plans for the layouts the decoder blocks use.
    pub windows: Vec<WindowPlan>,
}

impl TrajectoryContext {
    /// The window plan for a `(order, shifted)` layout.
    pub fn window_plan(&self, layout: (AxisOrder, bool)) -> Result<&WindowPlan> {
        self.windows
            .iter()
            .find(|p| p.order == layout.0 && (p.shift > 0) == layout.1)
            .or_else(|| {
                // A window of one anchor cannot be shifted: the unshifted plan is the same.
                self.windows.iter().find(|p| p.order == layout.0)
            })
            .ok_or_else(|| candle_core::Error::Msg(format!("no window plan for {layout:?}")))
    }

    /// Batch size `B`.
    pub fn batch(&self) -> Result<usize> {
        self.scene_tokens.dim(0)
    }

    /// Number of anchors `N`.
    pub fn num_anchors(&self) -> Result<usize> {
        self.scene_tokens.dim(1)
    }
}
