//! What one optimiser step did and where its time went, and its row of `metrics.csv`.

use serde::Serialize;

/// Where one optimiser step's time went, milliseconds. Forward and backward are summed over
/// the step's samples: with several workers they add up to more than the step's wall time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepTimes {
    /// Picking and copying the samples.
    pub data_ms: f64,
    /// Forward passes (losses), summed over the samples.
    pub forward_ms: f64,
    /// Backward passes, summed over the samples.
    pub backward_ms: f64,
    /// Clipping and the AdamW update.
    pub optimizer_ms: f64,
}

/// What one optimiser step did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepReport {
    /// 1-based index of the step just taken.
    pub step: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Mean loss over the step's samples.
    pub loss: f64,
    /// Mean flow-matching term (the whole loss in stage one); in the semantic stage, its
    /// cross-entropy.
    pub flow: f64,
    /// Mean gripper BCE (stage two; 0 in stage one); in the semantic stage, its geometry loss
    /// (0 without geometry labels).
    pub bce: f64,
    /// Mean joint-angle flow loss (stage two of GeomVLA-JA; 0 otherwise).
    pub joint: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Samples the step saw.
    pub samples: usize,
    /// Time split.
    pub times: StepTimes,
    /// `samples / wall time of the step`.
    pub samples_per_s: f64,
}

impl StepReport {
    /// The CSV header matching [`StepReport::csv_row`].
    pub const CSV_HEADER: &'static str = "step,lr,loss,flow,bce,joint,grad_norm,samples,samples_per_s,data_ms,forward_ms,backward_ms,optimizer_ms";

    /// One CSV row.
    pub fn csv_row(&self) -> String {
        let t = &self.times;
        format!(
            "{},{:.6e},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.4},{:.2},{:.2},{:.2},{:.2}",
            self.step,
            self.lr,
            self.loss,
            self.flow,
            self.bce,
            self.joint,
            self.grad_norm,
            self.samples,
            self.samples_per_s,
            t.data_ms,
            t.forward_ms,
            t.backward_ms,
            t.optimizer_ms
        )
    }
}
