//! What the CPU kernels share: when they may run (f32 on the CPU; for the inference-only ones,
//! nothing needs a gradient) and how they read their operands (contiguous f32 slices).

use candle_core::{CpuStorage, DType, Layout, Result, Tensor};

/// Whether every tensor can take an inference-only kernel: no gradient tracked, f32, on the CPU.
pub fn untracked_f32_cpu(ts: &[&Tensor]) -> bool {
    f32_cpu(ts) && ts.iter().all(|t| !t.track_op())
}

/// Whether every tensor is f32 on the CPU (what the kernels with a backward pass need).
pub fn f32_cpu(ts: &[&Tensor]) -> bool {
    ts.iter()
        .all(|t| t.dtype() == DType::F32 && t.device().is_cpu())
}

/// The contiguous f32 data of a CPU storage; `what` names the operand in the error.
pub fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        candle_core::bail!("{what} is not contiguous")
    };
    Ok(&s.as_slice::<f32>()?[start..end])
}
