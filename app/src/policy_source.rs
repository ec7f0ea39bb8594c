//! Which policy a command runs: a checkpoint directory, or the built-in trained `sim`
//! checkpoint embedded in the binary (`assets/policy/sim_stack_blocks/`).

use std::path::Path;

use anyhow::{Context, Result};
use candle_core::Device;
use geomvla_model::checkpoint;
use geomvla_viewer::runtime::runner::PolicyRunner;

/// How the built-in policy is named where a checkpoint directory would be.
pub const BUILTIN_POLICY: &str = "<built-in sim_stack_blocks>";

/// The built-in trained policy.
pub fn builtin_policy() -> Result<PolicyRunner> {
    let ckpt = checkpoint::load_from_memory(
        Path::new(BUILTIN_POLICY),
        geomvla_assets::SIM_POLICY_CONFIG,
        geomvla_assets::SIM_POLICY_WEIGHTS,
        &Device::Cpu,
    )
    .context("loading the built-in policy")?;
    Ok(PolicyRunner::from_checkpoint(ckpt))
}

/// The checkpoint in `dir`, or the built-in policy without one.
pub fn policy_or_builtin(dir: Option<&Path>) -> Result<PolicyRunner> {
    match dir {
        Some(d) => Ok(PolicyRunner::load(d)?),
        None => builtin_policy(),
    }
}
