//! `ActionConfig::context_positions`: with the conditioning tokens' positions in their values,
//! a small action denoiser learns to send its chunk to where a token is. The task: eight
//! scene tokens on a tabletop, seven alike ("table") and one unlike them ("block"), the tool
//! within 8 cm of the block, the demonstrated chunk every step at the block. With 3D RoPE
//! alone the position of the block token reaches the network only through how strongly each
//! action token attends to it; the test asks the denoiser with its positions in the values
//! to land at least twice as close after the same seeded training. (Measured: after 1500
//! steps RoPE alone is 6.2 cm off, no better than not moving, and with positions 0.7 cm;
//! after 4000, 6.3 against 0.45 cm.)

// A failed unwrap is this test failing, with its message.
#![allow(clippy::unwrap_used)]

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use geomvla_model::action::{
    ActionConditioning, ActionConfig, ActionDenoiser, ActionMode, ActionNormalizer, FlowPrediction,
    PROPRIO_DIM, proprio_features,
};
use geomvla_model::checkpoint::seeded_trainable;
use geomvla_model::rope3d::RopeBand;
use geomvla_model::rotation::RotationFormat;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const TOKENS: usize = 8;
const WIDTH: usize = 16;
const BATCH: usize = 16;

fn config(context_positions: bool) -> ActionConfig {
    ActionConfig {
        hidden_dim: 32,
        layers: 2,
        heads: 4,
        ffn_dim: 64,
        horizon: 4,
        arms: 1,
        rotation: RotationFormat::SixD,
        mode: ActionMode::CurrentRelative,
        normalizer: ActionNormalizer::new([-0.1; 3], [0.1; 3]),
        inference_steps: 3,
        prediction: FlowPrediction::Data,
        rope: RopeBand::TABLETOP,
        proprio_normalised: true,
        context_positions,
    }
}

/// A batch of the reaching task: `(scene, positions, language, proprio, target chunk)`, the
/// target in the action's normalised units.
fn batch(rng: &mut ChaCha8Rng, cfg: &ActionConfig) -> [Tensor; 5] {
    let dev = &Device::Cpu;
    let table: Vec<f32> = (0..WIDTH).map(|i| ((i as f32) * 0.7).sin()).collect();
    let block: Vec<f32> = (0..WIDTH).map(|i| ((i as f32) * 1.3).cos()).collect();
    let codec = cfg.codec();
    let (mut scene, mut positions): (Vec<f32>, Vec<f32>) = (vec![], vec![]);
    let (mut proprio, mut target): (Vec<f32>, Vec<f32>) = (vec![], vec![]);
    for _ in 0..BATCH {
        let at_block = rng.random_range(0..TOKENS);
        let mut block_xyz = [0.0; 3];
        for k in 0..TOKENS {
            let p = [
                rng.random_range(0.2..0.5),
                rng.random_range(-0.15..0.15),
                0.02,
            ];
            positions.extend(p.map(|v| v as f32));
            scene.extend(if k == at_block { &block } else { &table });
            if k == at_block {
                block_xyz = p;
            }
        }
        let rotation = UnitQuaternion::from_euler_angles(3.1, 0.2, 0.0);
        let ee = Isometry3::from_parts(
            Translation3::new(
                block_xyz[0] + rng.random_range(-0.08..0.08),
                block_xyz[1] + rng.random_range(-0.08..0.08),
                block_xyz[2] + rng.random_range(0.0..0.08),
            ),
            rotation,
        );
        proprio.extend(proprio_features(&ee, 1.0));
        let goal = Isometry3::from_parts(
            Translation3::new(block_xyz[0], block_xyz[1], block_xyz[2]),
            rotation,
        );
        for row in codec.encode(&ee, &vec![goal; cfg.horizon]) {
            target.extend(row.iter().map(|&v| v as f32));
        }
    }
    let t = cfg.tokens();
    [
        Tensor::from_vec(scene, (BATCH, TOKENS, WIDTH), dev).unwrap(),
        Tensor::from_vec(positions, (BATCH, TOKENS, 3), dev).unwrap(),
        Tensor::ones((BATCH, 2, WIDTH), DType::F32, dev).unwrap(),
        Tensor::from_vec(proprio, (BATCH, 1, PROPRIO_DIM), dev).unwrap(),
        Tensor::from_vec(target, (BATCH, t, cfg.action_dim()), dev).unwrap(),
    ]
}

fn normal(rng: &mut ChaCha8Rng, shape: (usize, usize, usize)) -> Tensor {
    let n = shape.0 * shape.1 * shape.2;
    let v: Vec<f32> = (0..n).map(|_| rng.sample(StandardNormal)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// Trains a seeded denoiser on the task; returns its mean distance (metres) from the block
/// over held-out batches, the chunk Euler-sampled.
fn trained_reach_error(context_positions: bool) -> f64 {
    let cfg = config(context_positions);
    let dev = &Device::Cpu;
    let (net, vm) = seeded_trainable(5, dev, |vb| ActionDenoiser::new(&cfg, WIDTH, vb)).unwrap();
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: 3e-3,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        },
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let ctx_of = |b: &[Tensor; 5]| {
        net.prepare(ActionConditioning {
            scene: &b[0],
            scene_positions: &b[1],
            scene_valid: None,
            language: &b[2],
            proprio: &b[3],
        })
        .unwrap()
    };
    let shape = (BATCH, cfg.tokens(), cfg.action_dim());
    for _ in 0..1500 {
        let b = batch(&mut rng, &cfg);
        let ctx = ctx_of(&b);
        let noise = normal(&mut rng, shape);
        let tau: Vec<f32> = (0..BATCH).map(|_| rng.random::<f32>()).collect();
        let tau = Tensor::from_vec(tau, BATCH, dev).unwrap();
        let grip = Tensor::ones((BATCH, cfg.tokens()), DType::F32, dev).unwrap();
        let loss = net.loss(&b[4], &grip, &noise, &tau, &ctx).unwrap();
        opt.backward_step(&loss.total).unwrap();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut error = 0.0;
    for _ in 0..4 {
        let b = batch(&mut rng, &cfg);
        let ctx = ctx_of(&b);
        let noise = normal(&mut rng, shape);
        let chunk = net
            .sample(&noise, &ctx, cfg.inference_steps)
            .unwrap()
            .actions;
        // Translation error in metres: the normalised units are 0.1 m here.
        let gap = (chunk.narrow(2, 0, 3).unwrap() - b[4].narrow(2, 0, 3).unwrap()).unwrap();
        let metres = (gap.sqr().unwrap().sum(2).unwrap().sqrt().unwrap() * 0.1).unwrap();
        error += metres.mean_all().unwrap().to_scalar::<f32>().unwrap() as f64 / 4.0;
    }
    error
}

#[test]
fn with_positions_in_the_values_the_chunk_finds_the_block() {
    let rope_only = trained_reach_error(false);
    let with_positions = trained_reach_error(true);
    eprintln!("reach error: RoPE only {rope_only:.4} m, with positions {with_positions:.4} m");
    assert!(
        with_positions < 0.5 * rope_only,
        "RoPE only {rope_only:.4} m, with positions {with_positions:.4} m"
    );
}
