//! Times the Florence-2 vision tower (`encode_image`: DaViT + projector) on this CPU with seeded
//! random weights, for the `tiny` and `base` configurations.
//!
//! Run: `cargo bench --profile dev -p geomvla-model --bench florence2_vision`
//! (the Python counterpart is `model/tools/florence2_vision_bench.py`). With `-- --profile`
//! it also prints where one run's time goes, per operation kind.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Instant;

use candle_core::{Device, Tensor};
use geomvla_model::florence2::{Florence2Config, Florence2Encoder, seeded_random_weights};
use geomvla_model::profile;

/// User+system CPU seconds of this process so far (Linux `/proc/self/stat`, 100 Hz ticks): the
/// machine is shared, so CPU time is reported beside wall time.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn bench(
    name: &str,
    cfg: &Florence2Config,
    iters: usize,
    profiled: bool,
) -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let enc = Florence2Encoder::new(cfg, seeded_random_weights(cfg, 7, &dev)?)?;
    let s = cfg.image_size();
    let px = Tensor::arange(0f32, (3 * s * s) as f32, &dev)?
        .reshape((1, 3, s, s))?
        .affine(0.37, 0.0)?
        .sin()?;
    let warm = enc.encode_image(&px)?;
    let mut times = Vec::with_capacity(iters);
    let cpu0 = cpu_seconds();
    for _ in 0..iters {
        let t = Instant::now();
        let out = enc.encode_image(&px)?;
        out.sum_all()?.to_scalar::<f32>()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = cpu_seconds()
        .zip(cpu0)
        .map(|(b, a)| format!("{:.1} ms", (b - a) * 1e3 / iters as f64))
        .unwrap_or_else(|| "n/a".into());
    times.sort_by(|a, b| a.total_cmp(b));
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "{name:5} {s}px → {:?}: median {:.1} ms, mean {:.1} ms, min {:.1} ms over {iters} runs; \
         CPU time {cpu} per run",
        warm.dims(),
        times[times.len() / 2],
        mean,
        times[0],
    );
    if profiled {
        profile::reset();
        profile::enable(true);
        let t = Instant::now();
        enc.encode_image(&px)?.sum_all()?.to_scalar::<f32>()?;
        let wall = t.elapsed();
        profile::enable(false);
        print!("{}", profile::report_table(wall));
    }
    Ok(())
}

fn main() -> candle_core::Result<()> {
    geomvla_model::allocator::reuse_freed_tensor_memory();
    println!(
        "Florence-2 vision tower (encode_image), batch 1, candle CPU, {} threads",
        candle_core::utils::get_num_threads()
    );
    // `FLORENCE2_BENCH=tiny` or `=base` runs one configuration only.
    let only = std::env::var("FLORENCE2_BENCH").ok();
    let run = |name: &str| only.as_deref().is_none_or(|o| o == name);
    let profiled = std::env::args().any(|a| a == "--profile");
    if run("tiny") {
        bench("tiny", &Florence2Config::tiny(), 20, profiled)?;
    }
    if run("base") {
        bench("base", &Florence2Config::base(), 3, profiled)?;
    }
    Ok(())
}
