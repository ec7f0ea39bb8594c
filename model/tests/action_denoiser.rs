//! The 3D action denoiser: action-mode round trips, gradients reach every parameter, the
//! numerically stable BCE, and metric token placement.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use candle_core::{D, DType, Device, Result, Tensor};
use candle_nn::{Optimizer, SGD, VarBuilder, VarMap};
use geomvla_model::action::{
    ActionCodec, ActionConditioning, ActionConfig, ActionContext, ActionDenoiser, ActionMode,
    ActionNormalizer, FlowPrediction, PROPRIO_DIM, bce_with_logits, proprio_features,
};
use geomvla_model::rope3d::RopeBand;
use geomvla_model::rotation::RotationFormat;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn pose(i: usize) -> Isometry3<f64> {
    let f = i as f64;
    Isometry3::from_parts(
        Translation3::new(0.3 + 0.05 * f.sin(), -0.1 + 0.02 * f, 0.2 + 0.03 * f.cos()),
        UnitQuaternion::from_euler_angles(0.2 * f.sin(), -0.4 + 0.1 * f, 0.9 * f.cos()),
    )
}

fn cfg(mode: ActionMode, rotation: RotationFormat, arms: usize) -> ActionConfig {
    ActionConfig {
        hidden_dim: 24,
        layers: 2,
        heads: 2,
        ffn_dim: 32,
        horizon: 3,
        arms,
        rotation,
        mode,
        normalizer: ActionNormalizer::new([-0.5, -0.6, -0.3], [0.9, 0.5, 0.8]),
        inference_steps: 2,
        prediction: FlowPrediction::Velocity,
        rope: Default::default(),
        proprio_normalised: false,
        context_positions: false,
    }
}

#[test]
fn every_action_mode_and_rotation_format_round_trips() {
    let current = pose(0);
    let chunk: Vec<_> = (1..8).map(pose).collect();
    for mode in [
        ActionMode::Absolute,
        ActionMode::CurrentRelative,
        ActionMode::Chained,
    ] {
        for rotation in [
            RotationFormat::Euler,
            RotationFormat::AxisAngle,
            RotationFormat::SixD,
        ] {
            let codec = ActionCodec {
                mode,
                rotation,
                normalizer: ActionNormalizer::new([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]),
            };
            let v = codec.encode(&current, &chunk);
            assert_eq!(v[0].len(), codec.dim());
            let back = codec.decode(&current, &v);
            for (a, b) in chunk.iter().zip(&back) {
                let dt = (a.translation.vector - b.translation.vector).norm();
                let dr = (a.rotation.to_rotation_matrix().matrix()
                    - b.rotation.to_rotation_matrix().matrix())
                .norm();
                assert!(
                    dt < 1e-12 && dr < 1e-12,
                    "{mode:?}/{rotation:?}: {dt} m, {dr} rad"
                );
            }
        }
    }
    // Chained deltas of a constant-velocity path are all equal; current-relative ones grow.
    let line: Vec<_> = (1..4)
        .map(|k| Isometry3::translation(0.1 * k as f64, 0.0, 0.0))
        .collect();
    let id = Isometry3::identity();
    let norm = ActionNormalizer::new([-1.0; 3], [1.0; 3]);
    let chained = ActionCodec {
        mode: ActionMode::Chained,
        rotation: RotationFormat::Euler,
        normalizer: norm,
    };
    let rel = ActionCodec {
        mode: ActionMode::CurrentRelative,
        ..chained
    };
    let c = chained.to_mode(&id, &line);
    let r = rel.to_mode(&id, &line);
    assert!((c[2].translation.vector.x - 0.1).abs() < 1e-12);
    assert!((r[2].translation.vector.x - 0.3).abs() < 1e-12);
}

#[test]
fn normaliser_widens_by_four_centimetres_and_inverts() {
    let samples = [Vector3::new(0.1, -0.2, 0.0), Vector3::new(0.5, 0.3, 0.4)];
    let n = ActionNormalizer::from_translations(&samples).unwrap();
    assert!((n.lo[0] - 0.06).abs() < 1e-12 && (n.hi[2] - 0.44).abs() < 1e-12);
    let lo = n.normalise(&Vector3::new(0.06, -0.24, -0.04));
    assert!((lo - Vector3::repeat(-1.0)).norm() < 1e-12);
    let p = Vector3::new(0.33, 0.01, 0.2);
    assert!((n.denormalise(&n.normalise(&p)) - p).norm() < 1e-12);
    assert!(ActionNormalizer::from_translations(&[]).is_none());
}

#[test]
fn bce_with_logits_is_stable_for_large_logits() -> Result<()> {
    let dev = Device::Cpu;
    let logits = Tensor::new(&[200f32, -200.0, 0.0], &dev)?;
    let right =
        bce_with_logits(&logits, &Tensor::new(&[1f32, 0.0, 1.0], &dev)?)?.to_scalar::<f32>()?;
    // (0 + 0 + ln 2) / 3
    assert!(
        (right - std::f32::consts::LN_2 / 3.0).abs() < 1e-6,
        "{right}"
    );
    let wrong =
        bce_with_logits(&logits, &Tensor::new(&[0f32, 1.0, 0.0], &dev)?)?.to_scalar::<f32>()?;
    assert!(
        ((wrong - (400.0 + std::f32::consts::LN_2) / 3.0) / wrong).abs() < 1e-6,
        "{wrong}"
    );
    Ok(())
}

struct Inputs {
    scene: Tensor,
    scene_pos: Tensor,
    lang: Tensor,
    proprio: Tensor,
}

fn inputs(arms: usize, dev: &Device) -> Result<Inputs> {
    let b = 2;
    let scene = Tensor::arange(0f32, (b * 9 * 16) as f32, dev)?
        .reshape((b, 9, 16))?
        .sin()?;
    let scene_pos =
        (Tensor::arange(0f32, (b * 9 * 3) as f32, dev)?.reshape((b, 9, 3))? * 0.05)?.cos()?;
    let lang = Tensor::arange(0f32, (b * 4 * 16) as f32, dev)?
        .reshape((b, 4, 16))?
        .cos()?;
    let mut p = Vec::new();
    for i in 0..b * arms {
        p.extend(proprio_features(&pose(i), 0.5));
    }
    let proprio = Tensor::from_vec(p, (b, arms, PROPRIO_DIM), dev)?;
    Ok(Inputs {
        scene,
        scene_pos,
        lang,
        proprio,
    })
}

/// The context of `net` for `x`, no scene mask.
fn prepared(net: &ActionDenoiser, x: &Inputs) -> Result<ActionContext> {
    net.prepare(ActionConditioning {
        scene: &x.scene,
        scene_positions: &x.scene_pos,
        scene_valid: None,
        language: &x.lang,
        proprio: &x.proprio,
    })
}

/// A new denoiser of `c` and its context for `x`, no scene mask.
fn fresh_and_prepared(
    c: &ActionConfig,
    x: &Inputs,
    dev: &Device,
) -> Result<(ActionDenoiser, ActionContext)> {
    let net = ActionDenoiser::new(
        c,
        16,
        VarBuilder::from_varmap(&VarMap::new(), DType::F32, dev),
    )?;
    let ctx = prepared(&net, x)?;
    Ok((net, ctx))
}

#[test]
fn every_parameter_gets_a_gradient_from_the_action_loss() -> Result<()> {
    let dev = Device::Cpu;
    for mode in [ActionMode::Absolute, ActionMode::Chained] {
        let c = cfg(mode, RotationFormat::SixD, 2);
        let vm = VarMap::new();
        let net = ActionDenoiser::new(&c, 16, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
        let x = inputs(2, &dev)?;
        let ctx = prepared(&net, &x)?;
        let t = c.tokens();
        let target =
            (Tensor::arange(0f32, (2 * t * 9) as f32, &dev)?.reshape((2, t, 9))? * 0.3)?.sin()?;
        let noise =
            (Tensor::arange(0f32, (2 * t * 9) as f32, &dev)?.reshape((2, t, 9))? * 0.7)?.cos()?;
        let grip = Tensor::from_vec((0..2 * t).map(|i| (i % 2) as f32).collect(), (2, t), &dev)?;
        let tau = Tensor::new(&[0.3f32, 0.8], &dev)?;
        // adaLN-zero: at initialisation the zero modulation weights block the gradient to the
        // conditioning path (time MLP, proprio conditioning), exactly as in DiT. One SGD step
        // makes them non-zero; from then on every parameter must be reached.
        let loss = net.loss(&target, &grip, &noise, &tau, &ctx)?;
        let mut sgd = SGD::new(vm.all_vars(), 0.05)?;
        sgd.backward_step(&loss.total)?;
        let ctx = prepared(&net, &x)?;
        let loss = net.loss(&target, &grip, &noise, &tau, &ctx)?;
        let total = loss.total.to_scalar::<f32>()?;
        assert!(total.is_finite() && total > 0.0);
        let grads = loss.total.backward()?;
        let data = vm.data().lock().unwrap();
        assert!(data.len() > 40, "only {} parameters", data.len());
        for (name, var) in data.iter() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{mode:?}: no gradient for {name}"));
            let norm = g.abs()?.sum_all()?.to_scalar::<f32>()?;
            assert!(norm > 0.0, "{mode:?}: zero gradient for {name}");
        }
    }
    Ok(())
}

#[test]
fn action_tokens_sit_at_their_metric_positions() -> Result<()> {
    let dev = Device::Cpu;
    let x = inputs(1, &dev)?;
    for mode in [
        ActionMode::Absolute,
        ActionMode::CurrentRelative,
        ActionMode::Chained,
    ] {
        let c = cfg(mode, RotationFormat::Euler, 1);
        let (net, ctx) = fresh_and_prepared(&c, &x, &dev)?;
        let codec = c.codec();
        let mut flat = Vec::new();
        let mut expected = Vec::new();
        for b in 0..2 {
            let current = pose(b);
            let chunk: Vec<_> = (0..3).map(|k| pose(10 + 3 * b + k)).collect();
            for v in codec.encode(&current, &chunk) {
                flat.extend(v.iter().map(|&f| f as f32));
            }
            for p in &chunk {
                expected.extend(p.translation.vector.iter().map(|&f| f as f32));
            }
        }
        let actions = Tensor::from_vec(flat, (2, 3, 6), &dev)?;
        let pos = net
            .token_positions(&actions, &ctx)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        for (a, e) in pos.iter().zip(&expected) {
            assert!((a - e).abs() < 1e-5, "{mode:?}: {a} vs {e}");
        }
        let s = net.sample(&Tensor::zeros((2, 3, 6), DType::F32, &dev)?, &ctx, 2)?;
        assert_eq!(s.actions.dims(), &[2, 3, 6]);
        assert_eq!(s.gripper_logit.dims(), &[2, 3]);
        assert_eq!(s.first.features.dims(), &[2, 3, 24]);
    }
    Ok(())
}

/// Max |a − b| over two equally shaped tensors.
fn max_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
    (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
}

#[test]
fn masked_scene_tokens_cannot_change_the_chunk() -> Result<()> {
    let dev = Device::Cpu;
    let c = cfg(ActionMode::CurrentRelative, RotationFormat::SixD, 1);
    let vm = VarMap::new();
    let net = ActionDenoiser::new(&c, 16, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let x = inputs(1, &dev)?;
    // Batch element 0 keeps its even tokens, element 1 its first five.
    let keep = [
        [1f32, 0., 1., 0., 1., 0., 1., 0., 1.],
        [1., 1., 1., 1., 1., 0., 0., 0., 0.],
    ];
    let valid = Tensor::new(&keep, &dev)?;
    let masked = (valid.ones_like()? - &valid)?;
    // Garbage (large features, far-away positions) in every masked token.
    let wild = |dims: (usize, usize, usize), scale: f64| -> Result<Tensor> {
        let n = dims.0 * dims.1 * dims.2;
        (Tensor::arange(0f32, n as f32, &dev)?.reshape(dims)? * 1.7)?.sin()? * scale
    };
    let junk_scene = (wild((2, 9, 16), 50.0)?.broadcast_mul(&masked.unsqueeze(2)?)?
        + x.scene.broadcast_mul(&valid.unsqueeze(2)?)?)?;
    let junk_pos = (wild((2, 9, 3), 3.0)?.broadcast_mul(&masked.unsqueeze(2)?)?
        + x.scene_pos.broadcast_mul(&valid.unsqueeze(2)?)?)?;
    let sample = |scene: &Tensor, pos: &Tensor, valid: Option<&Tensor>| -> Result<Tensor> {
        let ctx = net.prepare(ActionConditioning {
            scene,
            scene_positions: pos,
            scene_valid: valid,
            language: &x.lang,
            proprio: &x.proprio,
        })?;
        let noise = (Tensor::arange(0f32, 54.0, &dev)?.reshape((2, 3, 9))? * 0.37)?.sin()?;
        let s = net.sample(&noise, &ctx, 3)?;
        Tensor::cat(&[s.actions, s.gripper_logit.unsqueeze(2)?], 2)
    };
    let clean = sample(&x.scene, &x.scene_pos, Some(&valid))?;
    let junk = sample(&junk_scene, &junk_pos, Some(&valid))?;
    assert_eq!(
        max_diff(&clean, &junk)?,
        0.0,
        "a masked token moved the chunk"
    );
    // Without the mask the same garbage does move it: the check above can fail.
    let unmasked = sample(&junk_scene, &junk_pos, None)?;
    assert!(max_diff(&clean, &unmasked)? > 1e-3);
    // Masking equals leaving the tokens out (batch element 1: its first five tokens).
    let first5 = |t: &Tensor| t.narrow(0, 1, 1)?.narrow(1, 0, 5)?.contiguous();
    let x1 = Inputs {
        scene: first5(&x.scene)?,
        scene_pos: first5(&x.scene_pos)?,
        lang: x.lang.narrow(0, 1, 1)?.contiguous()?,
        proprio: x.proprio.narrow(0, 1, 1)?.contiguous()?,
    };
    let ctx = prepared(&net, &x1)?;
    let noise = (Tensor::arange(0f32, 54.0, &dev)?.reshape((2, 3, 9))? * 0.37)?.sin()?;
    let s = net.sample(&noise.narrow(0, 1, 1)?.contiguous()?, &ctx, 3)?;
    let left_out = Tensor::cat(&[s.actions, s.gripper_logit.unsqueeze(2)?], 2)?;
    let d = max_diff(&clean.narrow(0, 1, 1)?, &left_out)?;
    assert!(d < 1e-5, "masked vs left out: {d}");
    Ok(())
}

#[test]
fn a_data_prediction_is_the_chunk_the_velocity_points_at() -> Result<()> {
    let dev = Device::Cpu;
    let x = inputs(1, &dev)?;
    for prediction in [FlowPrediction::Velocity, FlowPrediction::Data] {
        let mut c = cfg(ActionMode::CurrentRelative, RotationFormat::SixD, 1);
        c.prediction = prediction;
        c.rope = RopeBand::TABLETOP;
        c.proprio_normalised = true;
        let (net, ctx) = fresh_and_prepared(&c, &x, &dev)?;
        let t = c.tokens();
        let noisy =
            (Tensor::arange(0f32, (2 * t * 9) as f32, &dev)?.reshape((2, t, 9))? * 0.4)?.sin()?;
        let tau = Tensor::new(&[0.25f32, 0.6], &dev)?;
        let out = net.velocity(&noisy, &tau, &ctx)?;
        // estimate = x_τ + (1 − τ)·u for either head, per sample.
        let remaining = Tensor::new(&[0.75f32, 0.4], &dev)?.reshape((2, 1, 1))?;
        let implied = (&noisy + out.velocity()?.broadcast_mul(&remaining)?)?;
        let err = (&implied - &out.estimate)?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert!(err < 1e-5, "{prediction:?}: estimate off by {err}");
        // The loss is the velocity error or the chunk error, summed over channels and
        // averaged over tokens.
        let target =
            (Tensor::arange(0f32, (2 * t * 9) as f32, &dev)?.reshape((2, t, 9))? * 0.3)?.cos()?;
        let noise = (&noisy - target.broadcast_mul(&tau.reshape((2, 1, 1))?)?)?
            .broadcast_div(&remaining)?;
        let grip = Tensor::zeros((2, t), DType::F32, &dev)?;
        let loss = net.loss(&target, &grip, &noise, &tau, &ctx)?;
        let want = match prediction {
            FlowPrediction::Velocity => (out.velocity()? - (&target - &noise)?)?,
            FlowPrediction::Data => (&out.estimate - &target)?,
        }
        .sqr()?
        .sum(D::Minus1)?
        .mean_all()?
        .to_scalar::<f32>()?;
        let got = loss.flow.to_scalar::<f32>()?;
        assert!(
            (got - want).abs() < 1e-4 * want.max(1.0),
            "{prediction:?}: loss {got} vs {want}"
        );
    }
    Ok(())
}
