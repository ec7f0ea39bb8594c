//! The 3D Scene Trajectory Denoiser: feature sampling, gradients, determinism, equivariance,
//! loss weights and trajectory integration.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use geomvla_model::morton::AxisOrder;
use geomvla_model::trajectory::{
    TrajectoryConfig, TrajectoryContext, TrajectoryDenoiser, WindowPlan, bilinear_sample_grid,
    integrate_trajectories,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const VLM_DIM: usize = 8;

fn randn(rng: &mut ChaCha8Rng, shape: &[usize], scale: f32) -> Result<Tensor> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal) * scale)
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu)
}

/// Builds a denoiser and overwrites every parameter with seeded values.
fn seeded_model(cfg: &TrajectoryConfig, seed: u64) -> Result<(VarMap, TrajectoryDenoiser)> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = TrajectoryDenoiser::new(cfg, VLM_DIM, vb)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        // Fan-in scaled weights (as the default init), small random biases, LN gains near 1.
        let dims = var.dims().to_vec();
        let t = if dims.len() == 2 {
            randn(&mut rng, &dims, 1.0 / (dims[1] as f32).sqrt())?
        } else if name.contains("norm_") && name.ends_with(".weight") {
            (randn(&mut rng, &dims, 0.1)? + 1.0)?
        } else {
            randn(&mut rng, &dims, 0.1)?
        };
        var.set(&t)?;
    }
    drop(data);
    Ok((varmap, model))
}

struct Inputs {
    anchors: Tensor,
    uv: Tensor,
    features: Tensor,
    global: Tensor,
}

fn inputs(rng: &mut ChaCha8Rng, b: usize, n: usize) -> Result<Inputs> {
    let anchors = randn(rng, &[b, n, 3], 0.2)?;
    let uv: Vec<f32> = (0..b * n * 2).map(|_| rng.random_range(0.0..1.0)).collect();
    Ok(Inputs {
        anchors,
        uv: Tensor::from_vec(uv, (b, n, 2), &Device::Cpu)?,
        features: randn(rng, &[b, 3, 3, VLM_DIM], 1.0)?,
        global: randn(rng, &[b, 5, VLM_DIM], 1.0)?,
    })
}

fn encode(model: &TrajectoryDenoiser, x: &Inputs) -> Result<TrajectoryContext> {
    model.encode(&x.anchors, &x.uv, &x.features, &x.global)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
    (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
}

#[test]
fn sampled_features_equal_grid_values_at_patch_centres() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let grid = candle_core::Var::from_tensor(&randn(&mut rng, &[2, 3, 4, 5], 1.0)?)?;
    let values = grid.as_tensor().to_dtype(DType::F32)?;
    // Every cell centre of both batch elements, plus the midpoint of cells (0,0) and (0,1).
    let mut uv = Vec::new();
    for _ in 0..2 {
        for r in 0..3 {
            for c in 0..4 {
                uv.extend([(c as f32 + 0.5) / 4.0, (r as f32 + 0.5) / 3.0]);
            }
        }
        uv.extend([0.25, 0.5 / 3.0]);
    }
    let uv = Tensor::from_vec(uv, (2, 13, 2), &Device::Cpu)?;
    let sampled = bilinear_sample_grid(grid.as_tensor(), &uv)?;
    assert_eq!(sampled.dims(), &[2, 13, 5]);
    let centres = sampled.narrow(1, 0, 12)?;
    assert!(max_abs_diff(&centres, &values.reshape((2, 12, 5))?)? < 1e-6);
    let mid = sampled.narrow(1, 12, 1)?.squeeze(1)?;
    let expected = ((values.get(0)?.get(0)?.narrow(0, 0, 1)?
        + values.get(0)?.get(0)?.narrow(0, 1, 1)?)?
        * 0.5)?;
    assert!(max_abs_diff(&mid.get(0)?, &expected.squeeze(0)?)? < 1e-6);
    // Gradients reach the feature map (needed when the VLM is fine-tuned).
    let grads = sampled.sum_all()?.backward()?;
    let g = grads
        .get(grid.as_tensor())
        .expect("gradient on the features");
    assert!(g.abs()?.sum_all()?.to_scalar::<f32>()? > 1.0);
    Ok(())
}

#[test]
fn every_parameter_gets_a_gradient_from_the_trajectory_loss() -> Result<()> {
    let mut cfg = TrajectoryConfig::tiny();
    // Four blocks visit all window layouts; 18 anchors with P = 4 need padding and masks.
    cfg.decoder_layers = 4;
    let (varmap, model) = seeded_model(&cfg, 2)?;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (b, n, h) = (2, 18, cfg.horizon);
    let x = inputs(&mut rng, b, n)?;
    let ctx = encode(&model, &x)?;
    assert_eq!(ctx.scene_tokens.dims(), &[b, n, cfg.hidden_dim]);
    assert_eq!(ctx.global_tokens.dims(), &[b, 5, cfg.hidden_dim]);
    assert_eq!(ctx.windows.len(), 4);
    let target = randn(&mut rng, &[b, n, h, 3], 0.01)?;
    let mask: Vec<f32> = (0..b * n * h).map(|i| (i % 5 != 0) as u8 as f32).collect();
    let mask = Tensor::from_vec(mask, (b, n, h), &Device::Cpu)?;
    let noise = randn(&mut rng, &[b, n, h, 3], 1.0)?;
    let tau = Tensor::new(&[0.3f32, 0.8], &Device::Cpu)?;
    let loss = model.loss(&target, &mask, &noise, &tau, &ctx)?;
    assert!(loss.to_scalar::<f32>()?.is_finite());
    let grads = loss.backward()?;
    let data = varmap.data().lock().unwrap();
    assert!(data.len() > 60, "{} parameters", data.len());
    let mut missing = Vec::new();
    for (name, var) in data.iter() {
        let g = grads
            .get(var.as_tensor())
            .map(|g| {
                g.abs()
                    .and_then(|a| a.sum_all())
                    .and_then(|s| s.to_scalar::<f32>())
            })
            .transpose()?;
        if !matches!(g, Some(v) if v > 0.0 && v.is_finite()) {
            missing.push(format!("{name}: {g:?}"));
        }
    }
    assert!(
        missing.is_empty(),
        "parameters without gradient: {missing:?}"
    );
    Ok(())
}

#[test]
fn outputs_are_deterministic_for_fixed_seed_and_noise() -> Result<()> {
    let cfg = TrajectoryConfig::tiny();
    let (_, a) = seeded_model(&cfg, 4)?;
    let (_, b) = seeded_model(&cfg, 4)?;
    let (_, other) = seeded_model(&cfg, 5)?;
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let x = inputs(&mut rng, 1, 16)?;
    let noise = randn(&mut rng, &[1, 16, cfg.horizon, 3], 1.0)?;
    let sa = a.sample(&noise, &encode(&a, &x)?, 3)?;
    let sa2 = a.sample(&noise, &encode(&a, &x)?, 3)?;
    let sb = b.sample(&noise, &encode(&b, &x)?, 3)?;
    let so = other.sample(&noise, &encode(&other, &x)?, 3)?;
    assert_eq!(sa.dims(), &[1, 16, cfg.horizon, 3]);
    assert_eq!(
        sa.flatten_all()?.to_vec1::<f32>()?,
        sa2.flatten_all()?.to_vec1::<f32>()?
    );
    assert_eq!(
        sa.flatten_all()?.to_vec1::<f32>()?,
        sb.flatten_all()?.to_vec1::<f32>()?
    );
    assert!(
        max_abs_diff(&sa, &so)? > 1e-4,
        "a different seed changes the output"
    );
    Ok(())
}

#[test]
fn reordering_the_anchors_reorders_the_prediction() -> Result<()> {
    // kNN graph and Morton windows depend on positions only, so the model is equivariant to
    // the order in which anchors are listed.
    let mut cfg = TrajectoryConfig::tiny();
    cfg.decoder_layers = 4;
    let (_, model) = seeded_model(&cfg, 8)?;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let n = 18;
    let x = inputs(&mut rng, 1, n)?;
    let f_tau = randn(&mut rng, &[1, n, cfg.horizon, 3], 1.0)?;
    let tau = Tensor::new(&[0.4f32], &Device::Cpu)?;
    let (v, feats) = model.velocity(&f_tau, &tau, &encode(&model, &x)?)?;
    assert_eq!(feats.dims(), &[1, n, cfg.horizon, cfg.hidden_dim]);
    let perm: Vec<u32> = (0..n as u32).rev().map(|i| (i * 7) % n as u32).collect();
    let mut sorted = perm.clone();
    sorted.sort();
    assert_eq!(sorted, (0..n as u32).collect::<Vec<_>>());
    let p = Tensor::new(perm.as_slice(), &Device::Cpu)?;
    let xp = Inputs {
        anchors: x.anchors.index_select(&p, 1)?,
        uv: x.uv.index_select(&p, 1)?,
        features: x.features.clone(),
        global: x.global.clone(),
    };
    let (vp, _) = model.velocity(&f_tau.index_select(&p, 1)?, &tau, &encode(&model, &xp)?)?;
    assert!(max_abs_diff(&vp, &v.index_select(&p, 1)?)? < 1e-4);
    Ok(())
}

#[test]
fn window_plans_gather_and_scatter_back_to_anchor_order() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let pts: Vec<Vec<[f32; 3]>> = (0..2)
        .map(|_| {
            (0..10)
                .map(|_| [0; 3].map(|_: u8| rng.random_range(-1.0f32..1.0)))
                .collect()
        })
        .collect();
    let plan = WindowPlan::new(&pts, 10, AxisOrder::Yxz, 4, true, &Device::Cpu)?;
    assert_eq!((plan.num_windows, plan.window, plan.shift), (3, 4, 2));
    let ids = Tensor::arange(0f32, 20.0, &Device::Cpu)?.reshape((20, 1))?;
    let slots = ids.index_select(&plan.gather, 0)?;
    let back = slots.index_select(&plan.scatter, 0)?;
    assert_eq!(
        back.flatten_all()?.to_vec1::<f32>()?,
        (0..20).map(|i| i as f32).collect::<Vec<_>>()
    );
    let mask = plan.mask.expect("padding needs a mask");
    assert_eq!(mask.dims(), &[2, 3, 4, 4]);
    Ok(())
}

#[test]
fn loss_weights_follow_the_motion_saliency_formula() -> Result<()> {
    let cfg = TrajectoryConfig::tiny();
    let (_, model) = seeded_model(&cfg, 11)?;
    let l = &cfg.loss;
    // Increments: static, at the threshold, fast, fast but masked out.
    let inc = Tensor::new(
        &[[[
            [0.0f32, 0.0, 0.0],
            [0.003, 0.004, 0.0],
            [0.05, 0.0, 0.0],
            [0.0, 0.05, 0.0],
        ]]],
        &Device::Cpu,
    )?;
    let mask = Tensor::new(&[[[1.0f32, 1.0, 1.0, 0.0]]], &Device::Cpu)?;
    let w = model
        .loss_weights(&inc, &mask)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
    let expect = |m: f64| {
        sig((m - l.motion_threshold) * l.sharpness / l.motion_threshold)
            .powf(l.saliency_exponent)
            .max(l.min_weight)
    };
    assert!((w[0] as f64 - l.min_weight).abs() < 1e-6, "{w:?}");
    assert!((w[1] as f64 - expect(0.005)).abs() < 1e-5 && (w[1] - 0.5).abs() < 1e-5);
    assert!((w[2] as f64 - expect(0.05)).abs() < 1e-6 && w[2] > 0.99);
    assert_eq!(w[3], 0.0);
    // Normalisation round trip.
    let back = model.denormalise(&model.normalise(&inc)?)?;
    assert!(max_abs_diff(&back, &inc)? < 1e-7);
    Ok(())
}

#[test]
fn integrate_trajectories_is_a_cumulative_sum_from_the_anchor() -> Result<()> {
    let dev = Device::Cpu;
    let anchors = Tensor::new(&[[[1.0f32, 2.0, 3.0], [0.0, 0.0, -1.0]]], &dev)?;
    let inc = Tensor::new(
        &[[
            [[0.1f32, 0.0, 0.0], [0.1, 0.2, 0.0], [0.0, 0.0, 0.5]],
            [[0.0f32, 1.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]],
        ]],
        &dev,
    )?;
    let q = integrate_trajectories(&anchors, &inc)?;
    let expected = Tensor::new(
        &[[
            [[1.1f32, 2.0, 3.0], [1.2, 2.2, 3.0], [1.2, 2.2, 3.5]],
            [[0.0f32, 1.0, -1.0], [0.0, 2.0, -1.0], [-1.0, 2.0, -1.0]],
        ]],
        &dev,
    )?;
    assert!(max_abs_diff(&q, &expected)? < 1e-6);
    Ok(())
}

#[test]
fn bad_shapes_and_configs_are_rejected() -> Result<()> {
    let mut cfg = TrajectoryConfig::tiny();
    let (_, model) = seeded_model(&cfg, 12)?;
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let x = inputs(&mut rng, 1, 16)?;
    let wrong = randn(&mut rng, &[1, 3, 3, VLM_DIM + 1], 1.0)?;
    let err = model
        .encode(&x.anchors, &x.uv, &wrong, &x.global)
        .unwrap_err()
        .to_string();
    assert!(err.contains("patch features"), "{err}");
    let mut bad = x.anchors.flatten_all()?.to_vec1::<f32>()?;
    bad[3 * 5 + 1] = f32::NAN;
    let bad = Tensor::from_vec(bad, (1, 16, 3), &Device::Cpu)?;
    let err = model
        .encode(&bad, &x.uv, &x.features, &x.global)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("anchor 5 of batch element 0 is not finite"),
        "{err}"
    );
    let ctx = encode(&model, &x)?;
    let f = randn(&mut rng, &[1, 16, cfg.horizon + 1, 3], 1.0)?;
    let err = model
        .velocity(&f, &Tensor::new(&[0.0f32], &Device::Cpu)?, &ctx)
        .unwrap_err();
    assert!(err.to_string().contains("F_tau has shape"), "{err}");
    cfg.heads = 5;
    let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
    let err = TrajectoryDenoiser::new(&cfg, VLM_DIM, vb)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not divisible by heads 5"), "{err}");
    Ok(())
}

#[test]
fn presets_match_the_paper_table() {
    let rows = [
        (TrajectoryConfig::calvin(), 512, 6, 8, 16),
        (TrajectoryConfig::libero(), 384, 6, 8, 8),
        (TrajectoryConfig::robotwin(), 320, 6, 8, 8),
        (TrajectoryConfig::real_world(), 128, 4, 8, 8),
    ];
    for (c, d, e, l, h) in rows {
        assert_eq!(
            (c.hidden_dim, c.encoder_layers, c.decoder_layers, c.heads),
            (d, e, l, h)
        );
        assert_eq!((c.horizon, c.num_anchors()), (15, 400));
        c.validate().unwrap();
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<TrajectoryConfig>(&json).unwrap(), c);
    }
}

#[test]
fn a_few_adamw_steps_reduce_the_loss_on_a_fixed_batch() -> Result<()> {
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};
    let cfg = TrajectoryConfig::tiny();
    let (varmap, model) = seeded_model(&cfg, 15)?;
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (n, h) = (16, cfg.horizon);
    let x = inputs(&mut rng, 1, n)?;
    let target = randn(&mut rng, &[1, n, h, 3], 0.01)?;
    let mask = Tensor::ones((1, n, h), DType::F32, &Device::Cpu)?;
    let noise = randn(&mut rng, &[1, n, h, 3], 1.0)?;
    let tau = Tensor::new(&[0.5f32], &Device::Cpu)?;
    let params = ParamsAdamW {
        lr: 1e-3,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params)?;
    let mut losses = Vec::new();
    for _ in 0..80 {
        let ctx = encode(&model, &x)?;
        let loss = model.loss(&target, &mask, &noise, &tau, &ctx)?;
        losses.push(loss.to_scalar::<f32>()?);
        opt.backward_step(&loss)?;
    }
    let (first, last) = (losses[0], *losses.last().unwrap());
    assert!(last < 0.2 * first, "loss {first} → {last}: {losses:?}");
    Ok(())
}

#[test]
fn observation_to_predicted_trajectories() -> Result<()> {
    use geomvla_model::lifting::{lift_anchors, stack_grids};
    use geomvla_model::observation::CameraView;
    use nalgebra::Isometry3;
    let cfg = TrajectoryConfig::tiny();
    let (_, model) = seeded_model(&cfg, 16)?;
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (w, h) = (32u32, 24u32);
    let view = CameraView {
        name: "cam_high".into(),
        width: w,
        height: h,
        rgb: vec![0; (3 * w * h) as usize],
        depth_m: (0..w * h).map(|_| rng.random_range(0.5f32..1.0)).collect(),
        fx: 30.0,
        fy: 30.0,
        cx: 15.5,
        cy: 11.5,
        t_base_cam: Isometry3::translation(0.0, 0.0, 0.8),
    };
    let grids =
        [lift_anchors(&view, cfg.anchor_grid)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?];
    let (anchors, uv, mask) = stack_grids(&grids, &Device::Cpu)?;
    let n = cfg.num_anchors();
    assert_eq!(
        (anchors.dims(), uv.dims(), mask.dims()),
        (&[1, n, 3][..], &[1, n, 2][..], &[1, n][..])
    );
    let features = randn(&mut rng, &[1, 3, 3, VLM_DIM], 1.0)?;
    let global = randn(&mut rng, &[1, 4, VLM_DIM], 1.0)?;
    let ctx = model.encode(&anchors, &uv, &features, &global)?;
    let noise = randn(&mut rng, &[1, n, cfg.horizon, 3], 1.0)?;
    let inc = model.sample(&noise, &ctx, cfg.flow_steps)?;
    let q = integrate_trajectories(&ctx.anchors, &inc)?;
    assert_eq!(q.dims(), &[1, n, cfg.horizon, 3]);
    let first = (q.narrow(2, 0, 1)?.squeeze(2)? - &anchors)?;
    assert!(max_abs_diff(&first, &inc.narrow(2, 0, 1)?.squeeze(2)?)? < 1e-6);
    assert!(
        q.flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .all(|v| v.is_finite())
    );
    Ok(())
}
