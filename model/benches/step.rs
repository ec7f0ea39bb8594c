//! `GeomVla::step` latency split into VLM / trajectory field / action policy (+ the display-only
//! full trajectory denoising), for the tiny and real-world presets on random weights.
//!
//! Run: `cargo bench --profile dev -p geomvla-model --bench step` (`-- --profile` adds the
//! per-operation-kind profile of one step per preset: matmul, attention, layer norm, …).
//! Env: `GEOMVLA_BENCH_PRESETS` (comma list, default `tiny,real_world`),
//! `GEOMVLA_BENCH_RUNS` (timed runs per preset; default 10 for tiny, 2 for the others).
//! Timed runs of the paper-size presets skip the display-only trajectory denoising (its cost
//! is printed from the warm-up step).
//! The paper reports 37 / 38 / 202 ms (VLM / trajectory field / action policy) for CALVIN on
//! one NVIDIA L40S.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

#[path = "../tests/policy_common/mod.rs"]
mod policy_common;

use std::time::Instant;

use candle_core::Device;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::observation::Observation;
use geomvla_model::policy::{StepOptions, StepTimings, parameter_counts};
use geomvla_model::profile;
use nalgebra::Point3;
use policy_common::{look_at, view};

fn observation(cfg: &GeomVlaConfig) -> Observation {
    let mut obs = policy_common::tiny_observation();
    if cfg.preset != "tiny" {
        obs.views = cfg
            .views
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let eye = Point3::new(
                    -0.2 + 0.25 * i as f64,
                    -0.3 + 0.3 * i as f64,
                    0.6 - 0.1 * i as f64,
                );
                view(name, 640, 480, look_at(eye, Point3::new(0.35, 0.0, 0.0)))
            })
            .collect();
        obs.proprio = (0..cfg.action.arms)
            .map(|_| obs.proprio[0].clone())
            .collect();
    }
    obs
}

fn mean(xs: &[StepTimings]) -> StepTimings {
    let n = xs.len().max(1) as f64;
    let sum = |f: fn(&StepTimings) -> f64| xs.iter().map(f).sum::<f64>() / n;
    StepTimings {
        vlm_ms: sum(|t| t.vlm_ms),
        trajectory_ms: sum(|t| t.trajectory_ms),
        action_ms: sum(|t| t.action_ms),
        display_ms: sum(|t| t.display_ms),
        total_ms: sum(|t| t.total_ms),
    }
}

fn main() {
    geomvla_model::allocator::reuse_freed_tensor_memory();
    let presets =
        std::env::var("GEOMVLA_BENCH_PRESETS").unwrap_or_else(|_| "tiny,real_world".into());
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let profiled = std::env::args().any(|a| a == "--profile");
    println!("GeomVla::step on CPU ({threads} threads available), random weights");
    for preset in presets.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let cfg = GeomVlaConfig::preset(preset).expect("preset");
        let runs: usize = std::env::var("GEOMVLA_BENCH_RUNS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(if preset == "tiny" { 10 } else { 2 });
        let counts = parameter_counts(&cfg).expect("counts");
        let total: usize = counts.iter().map(|(_, n)| n).sum();
        let t = Instant::now();
        let (model, _) = random_weights(&cfg, 0, &Device::Cpu).expect("build");
        let build_s = t.elapsed().as_secs_f64();
        let obs = observation(&cfg);
        println!(
            "\n[{preset}] {} views {}x{} → Florence-2 {} px, action hidden {} × {} layers, horizon {}, \
             {} Euler steps; {:.1} M parameters ({}); built in {build_s:.1} s",
            obs.views.len(),
            obs.views[0].width,
            obs.views[0].height,
            cfg.florence2.image_size,
            cfg.action.hidden_dim,
            cfg.action.layers,
            cfg.action.horizon,
            cfg.action.inference_steps,
            total as f64 / 1e6,
            counts
                .iter()
                .map(|(k, n)| format!("{k} {:.2} M", *n as f64 / 1e6))
                .collect::<Vec<_>>()
                .join(", "),
        );
        let warm = model.step(&obs, 0).expect("step").timings;
        println!(
            "  warm-up (with display): VLM {:.1} ms | trajectory field {:.1} ms | action policy {:.1} ms | \
             display denoising {:.1} ms | total {:.1} ms",
            warm.vlm_ms, warm.trajectory_ms, warm.action_ms, warm.display_ms, warm.total_ms
        );
        // The paper-size presets skip the display-only denoising in the timed runs.
        let options = StepOptions {
            display_trajectories: preset == "tiny",
        };
        let mut all = Vec::with_capacity(runs);
        for i in 0..runs {
            let p = model.step_with(&obs, i as u64 + 1, options).expect("step");
            all.push(p.timings);
        }
        let m = mean(&all);
        let policy = m.vlm_ms + m.trajectory_ms + m.action_ms;
        println!(
            "  mean of {runs}: VLM {:.1} ms | trajectory field {:.1} ms | action policy {:.1} ms | \
             policy step {:.1} ms | display denoising {:.1} ms | total {:.1} ms",
            m.vlm_ms, m.trajectory_ms, m.action_ms, policy, m.display_ms, m.total_ms
        );
        if profiled {
            profile::reset();
            profile::enable(true);
            let t = Instant::now();
            model.step_with(&obs, 0, options).expect("step");
            let wall = t.elapsed();
            profile::enable(false);
            print!("{}", profile::report_table(wall));
        }
    }
}
