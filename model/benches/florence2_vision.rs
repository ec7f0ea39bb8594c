//! Times the Florence-2 vision tower (`encode_image`: DaViT + projector) on this CPU with seeded
//! random weights, for the `tiny` and `base` configurations.
//!
//! Run: `cargo bench --profile dev -p geomvla-model --bench florence2_vision`
//! (the Python counterpart is `model/tools/florence2_vision_bench.py`).

use std::time::Instant;

use candle_core::{Device, Tensor};
use geomvla_model::florence2::{Florence2Config, Florence2Encoder, seeded_random_weights};

fn bench(name: &str, cfg: &Florence2Config, iters: usize) -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let enc = Florence2Encoder::new(cfg, seeded_random_weights(cfg, 7, &dev)?)?;
    let s = cfg.image_size();
    let px = Tensor::arange(0f32, (3 * s * s) as f32, &dev)?
        .reshape((1, 3, s, s))?
        .affine(0.37, 0.0)?
        .sin()?;
    let warm = enc.encode_image(&px)?;
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        let out = enc.encode_image(&px)?;
        out.sum_all()?.to_scalar::<f32>()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "{name:5} {s}px → {:?}: median {:.1} ms, mean {:.1} ms, min {:.1} ms over {iters} runs",
        warm.dims(),
        times[times.len() / 2],
        mean,
        times[0],
    );
    Ok(())
}

fn main() -> candle_core::Result<()> {
    println!(
        "Florence-2 vision tower (encode_image), batch 1, candle CPU, {} threads",
        candle_core::utils::get_num_threads()
    );
    bench("tiny", &Florence2Config::tiny(), 20)?;
    bench("base", &Florence2Config::base(), 3)?;
    Ok(())
}
