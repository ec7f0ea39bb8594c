//! Timing of the 3D Scene Trajectory Denoiser on the CPU: one encoder + decoder velocity
//! evaluation and a full 5-step Euler sample, N = 400 anchors, H = 15, batch 1.
//!
//! Run: `cargo bench --profile dev -p geomvla-model --bench trajectory`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Instant;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use geomvla_model::trajectory::{TrajectoryConfig, TrajectoryDenoiser};

/// Florence-2-base projection width, its 24×24 patch grid, pooled + 16 language tokens.
const VLM_DIM: usize = 768;
const GRID: usize = 24;
const GLOBAL_TOKENS: usize = 17;
const REPEATS: usize = 5;

fn time<F: FnMut() -> Result<()>>(mut f: F) -> Result<(f64, f64)> {
    f()?; // warm-up
    let mut times = Vec::with_capacity(REPEATS);
    for _ in 0..REPEATS {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    Ok((min, times.iter().sum::<f64>() / REPEATS as f64))
}

fn bench(name: &str, mut cfg: TrajectoryConfig) -> Result<()> {
    cfg.horizon = 15;
    cfg.anchor_grid = 20;
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let model = TrajectoryDenoiser::new(
        &cfg,
        VLM_DIM,
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
    )?;
    let n = cfg.num_anchors();
    let anchors = (Tensor::rand(0f32, 1.0, (1, n, 3), &dev)? * 0.5)?;
    let uv = Tensor::rand(0f32, 1.0, (1, n, 2), &dev)?;
    let features = Tensor::randn(0f32, 1.0, (1, GRID, GRID, VLM_DIM), &dev)?;
    let global = Tensor::randn(0f32, 1.0, (1, GLOBAL_TOKENS, VLM_DIM), &dev)?;
    let noise = Tensor::randn(0f32, 1.0, (1, n, cfg.horizon, 3), &dev)?;
    let tau = Tensor::zeros(1, DType::F32, &dev)?;
    let (enc, enc_mean) = time(|| {
        model.encode(&anchors, &uv, &features, &global)?;
        Ok(())
    })?;
    let (one, one_mean) = time(|| {
        let ctx = model.encode(&anchors, &uv, &features, &global)?;
        model.velocity(&noise, &tau, &ctx)?;
        Ok(())
    })?;
    let (full, full_mean) = time(|| {
        let ctx = model.encode(&anchors, &uv, &features, &global)?;
        model.sample(&noise, &ctx, 5)?;
        Ok(())
    })?;
    println!(
        "{name:<10} C={:<4} enc={} dec={}  encode {enc:7.1} ms (mean {enc_mean:7.1})  \
         encode+velocity {one:7.1} ms (mean {one_mean:7.1})  encode+5-step sample {full:7.1} ms \
         (mean {full_mean:7.1})",
        cfg.hidden_dim, cfg.encoder_layers, cfg.decoder_layers
    );
    Ok(())
}

fn main() -> Result<()> {
    println!(
        "trajectory denoiser, CPU, batch 1, N = 400, H = 15, patch grid {GRID}², D_vlm = {VLM_DIM}, \
         M = {GLOBAL_TOKENS}, min (mean) of {REPEATS} runs"
    );
    // The figures depend heavily on what else runs on the machine: print the load.
    if let Ok(load) = std::fs::read_to_string("/proc/loadavg") {
        println!("load average at start: {}", load.trim());
    }
    bench("tiny", TrajectoryConfig::tiny())?;
    bench("real-world", TrajectoryConfig::real_world())?;
    Ok(())
}
