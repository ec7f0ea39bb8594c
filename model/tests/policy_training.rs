//! The whole policy is trainable with the action loss (stage two of the paper): gradients reach
//! Florence-2, the motion fusion's zero-initialised scale, the action denoiser and — once that
//! scale has moved — the trajectory denoiser.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use candle_core::{DType, Device, Tensor};
use candle_nn::{Optimizer, SGD, VarBuilder, VarMap};
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::policy::{ActionTarget, GeomVla};
use nalgebra::{Isometry3, Translation3};
use policy_common::tiny_observation;

fn grad_norm(grads: &candle_core::backprop::GradStore, t: &Tensor) -> f32 {
    grads.get(t).map_or(0.0, |g| {
        g.abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    })
}

/// A chunk of `h` steps from `ee`, step `k` moved by `k·step` metres, the gripper open where
/// `open(k)` (0-based).
fn straight_chunk(
    ee: Isometry3<f64>,
    h: usize,
    step: [f64; 3],
    open: impl Fn(usize) -> bool,
) -> ActionTarget {
    ActionTarget {
        poses: vec![
            (1..=h)
                .map(|k| {
                    let k = k as f64;
                    Translation3::new(step[0] * k, step[1] * k, step[2] * k) * ee
                })
                .collect(),
        ],
        gripper_open: vec![(0..h).map(|k| if open(k) { 1.0 } else { 0.0 }).collect()],
        joints: Vec::new(),
    }
}

#[test]
fn action_loss_trains_every_stage_of_the_policy() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let vm = VarMap::new();
    let model = GeomVla::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let obs = tiny_observation();
    let ee = obs.proprio[0].ee_pose_base;
    let h = cfg.action.horizon;
    let target = straight_chunk(ee, h, [0.01, 0.0, -0.01], |k| k < h / 2);
    let vars = |prefix: &str| -> Vec<(String, Tensor)> {
        vm.data()
            .lock()
            .unwrap()
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect()
    };
    let loss = model.action_loss(&obs, &target, 1).unwrap();
    assert!(loss.total.to_scalar::<f32>().unwrap().is_finite());
    let grads = loss.total.backward().unwrap();
    let reached = |prefix: &str, grads: &candle_core::backprop::GradStore| {
        vars(prefix)
            .iter()
            .filter(|(_, t)| grad_norm(grads, t) > 0.0)
            .count()
    };
    assert!(reached("florence2.vision_tower", &grads) > 0);
    assert!(reached("florence2.language_model", &grads) > 0);
    assert!(reached("action.", &grads) > 0);
    let alpha = vars("motion.residual_scale").pop().unwrap().1;
    assert!(
        grad_norm(&grads, &alpha) > 0.0,
        "the fusion scale gets a gradient"
    );
    // α = 0: the motion path is cut at initialisation, exactly as designed.
    assert_eq!(reached("trajectory.", &grads), 0);

    let mut sgd = SGD::new(vm.all_vars(), 0.05).unwrap();
    sgd.step(&grads).unwrap();
    let grads = model
        .action_loss(&obs, &target, 2)
        .unwrap()
        .total
        .backward()
        .unwrap();
    assert!(reached("trajectory.encoder", &grads) > 0);
    assert!(reached("trajectory.decoder", &grads) > 0);

    // Targets of the wrong length are refused.
    let short = ActionTarget {
        poses: vec![target.poses[0][..1].to_vec()],
        gripper_open: vec![vec![1.0]],
        joints: Vec::new(),
    };
    let e = model.action_loss(&obs, &short, 0).unwrap_err().to_string();
    assert!(
        e.contains("1 arm(s)") && e.contains(&format!("{h} steps")),
        "{e}"
    );
}

/// A frozen VLM's tokens, kept by the feature cache, give the loss and the denoisers'
/// gradients of encoding again; the cache keeps one entry per observation and tells a changed
/// image or instruction apart.
#[test]
fn a_frozen_vlm_with_its_feature_cache_gives_the_same_loss_and_gradients() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let plain = GeomVla::new(&cfg, vb).unwrap().with_frozen_vlm(true);
    let cached = plain.clone().with_feature_cache();
    let obs = tiny_observation();
    let ee = obs.proprio[0].ee_pose_base;
    let h = cfg.action.horizon;
    let target = straight_chunk(ee, h, [0.01, 0.0, 0.0], |_| true);
    let mut other_image = obs.clone();
    other_image.views[1].rgb[7] ^= 1;
    let mut other_text = obs.clone();
    other_text.instruction.push('!');
    let weights: Vec<Tensor> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.starts_with("action."))
        .map(|(_, v)| v.as_tensor().clone())
        .collect();
    for o in [&obs, &obs, &other_image, &other_text] {
        for seed in [1, 2] {
            let want = plain.action_loss(o, &target, seed).unwrap().total;
            let got = cached.action_loss(o, &target, seed).unwrap().total;
            assert_eq!(
                got.to_scalar::<f32>().unwrap(),
                want.to_scalar::<f32>().unwrap()
            );
            let (gw, gg) = (want.backward().unwrap(), got.backward().unwrap());
            for w in &weights {
                assert_eq!(grad_norm(&gw, w), grad_norm(&gg, w));
            }
        }
    }
    assert_eq!(cached.feature_cache_len(), 3);
}

/// With DaViT's first stages fixed, their kept output gives the loss and gradients of the whole
/// VLM path; no gradient reaches the fixed stages, the later ones and the encoder still get
/// theirs; the stem cache keeps one entry per camera image.
#[test]
fn fixed_first_vision_stages_keep_the_loss_and_cut_only_their_gradients() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let plain = GeomVla::new(&cfg, vb).unwrap();
    let fixed = plain.clone().with_frozen_vision_stages(2);
    let obs = tiny_observation();
    let ee = obs.proprio[0].ee_pose_base;
    let h = cfg.action.horizon;
    let target = straight_chunk(ee, h, [0.0, 0.01, 0.0], |_| false);
    let vars: Vec<(String, Tensor)> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let stage_of = |name: &str| {
        ["convs", "blocks"].iter().find_map(|part| {
            let rest = name.strip_prefix(&format!("florence2.vision_tower.{part}."))?;
            rest.split('.').next()?.parse::<usize>().ok()
        })
    };
    for seed in [3, 4] {
        let want = plain.action_loss(&obs, &target, seed).unwrap().total;
        let got = fixed.action_loss(&obs, &target, seed).unwrap().total;
        let (w, g) = (
            want.to_scalar::<f32>().unwrap(),
            got.to_scalar::<f32>().unwrap(),
        );
        assert!((w - g).abs() <= 1e-5 * w.abs(), "loss {g} against {w}");
        let (gw, gg) = (want.backward().unwrap(), got.backward().unwrap());
        let (mut cut, mut kept) = (0, 0);
        for (name, t) in &vars {
            match stage_of(name) {
                Some(s) if s < 2 => {
                    assert!(grad_norm(&gw, t) > 0.0, "{name} trains in the plain path");
                    assert_eq!(grad_norm(&gg, t), 0.0, "{name} is fixed");
                    cut += 1;
                }
                // A key projection's bias adds the same score to every key of a query, which
                // softmax ignores: its gradient is zero in exact arithmetic, so both paths give
                // rounding noise there (about 1e-6, differing run to run) and it is skipped.
                _ if name.ends_with("k_proj.bias") => {}
                // The fixed stages run the inference kernels (a rational erf within 5e-7 in
                // GELU, fused attention), whose output differs from the differentiable ops' in
                // the last bits; the later stages' gradient norms carry that as about 1e-4.
                _ if name.starts_with("florence2.") => {
                    let (a, b) = (grad_norm(&gw, t), grad_norm(&gg, t));
                    assert!(
                        (a - b).abs() <= 1e-3 * a.abs().max(1e-6),
                        "{name}: {b} against {a}"
                    );
                    kept += usize::from(stage_of(name).is_some() && b > 0.0);
                }
                _ => {}
            }
        }
        assert!(
            cut > 0 && kept > 0,
            "{cut} fixed, {kept} later-stage tensors with gradients"
        );
    }
    assert_eq!(fixed.stem_cache_len(), obs.views.len());
    // More stages than DaViT has are refused, naming both counts.
    let e = plain
        .clone()
        .with_frozen_vision_stages(9)
        .action_loss(&obs, &target, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("4 stages") && e.contains('9'), "{e}");
}

/// Stage one's trajectory denoiser kept fixed in stage two: no gradient reaches it while the
/// motion fusion and the action denoiser get theirs; its kept stage (frozen VLM) gives the loss
/// and gradients of running it again, one entry per observation, told apart by image and
/// instruction.
#[test]
fn a_frozen_trajectory_denoiser_is_kept_per_observation_and_gets_no_gradient() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let plain = GeomVla::new(&cfg, vb).unwrap().with_frozen_vlm(true);
    // Open the fusion's zero-initialised gate, so gradients reach the motion tokens' sources.
    let vars: Vec<(String, candle_core::Var)> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let gate = &vars
        .iter()
        .find(|(k, _)| k == "motion.residual_scale")
        .unwrap()
        .1;
    gate.set(&Tensor::new(&[0.5f32], &Device::Cpu).unwrap())
        .unwrap();
    let cached = plain.clone().with_frozen_trajectory(true);
    let rerun = plain
        .clone()
        .with_frozen_vlm(false)
        .with_frozen_trajectory(true);
    let obs = tiny_observation();
    let ee = obs.proprio[0].ee_pose_base;
    let target = straight_chunk(ee, cfg.action.horizon, [0.0, 0.0, 0.01], |k| k < 2);
    let mut other_image = obs.clone();
    other_image.views[0].rgb[11] ^= 1;
    let mut other_text = obs.clone();
    other_text.instruction.push('!');
    let grads = |loss: &Tensor, prefix: &str| -> f32 {
        let g = loss.backward().unwrap();
        vars.iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, v)| grad_norm(&g, v.as_tensor()))
            .sum()
    };
    let trained = plain.action_loss(&obs, &target, 1).unwrap().total;
    assert!(
        grads(&trained, "trajectory.") > 0.0,
        "the paper's stage two trains it"
    );
    for o in [&obs, &obs, &other_image, &other_text] {
        for seed in [1, 2] {
            let got = cached.action_loss(o, &target, seed).unwrap().total;
            let want = rerun.action_loss(o, &target, seed).unwrap().total;
            assert_eq!(
                got.to_scalar::<f32>().unwrap(),
                want.to_scalar::<f32>().unwrap()
            );
            assert_eq!(grads(&got, "trajectory."), 0.0);
            assert_eq!(grads(&want, "trajectory."), 0.0);
            for trains in ["motion.pool_k", "action."] {
                let (g, w) = (grads(&got, trains), grads(&want, trains));
                assert!(g > 0.0 && g == w, "{trains}: {g} against {w}");
            }
        }
    }
    assert_eq!(cached.trajectory_cache_len(), 3);
    assert_eq!(rerun.trajectory_cache_len(), 0);
}

/// Feature noise is a training-only regulariser: it changes the action loss (the same way
/// for the same seed, another way for another), leaves it as it was at 0, and never reaches
/// a policy step.
#[test]
fn feature_noise_changes_the_action_loss_per_seed_and_never_the_step() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let plain = GeomVla::new(&cfg, vb).unwrap();
    let noisy = plain.clone().with_feature_noise(0.5);
    let off = plain.clone().with_feature_noise(0.0);
    let obs = tiny_observation();
    let target = straight_chunk(
        obs.proprio[0].ee_pose_base,
        cfg.action.horizon,
        [0.01, 0.0, 0.0],
        |_| true,
    );
    let loss = |m: &GeomVla, seed| {
        m.action_loss(&obs, &target, seed)
            .unwrap()
            .total
            .to_scalar::<f32>()
            .unwrap()
    };
    assert_eq!(loss(&off, 1), loss(&plain, 1));
    assert_ne!(loss(&noisy, 1), loss(&plain, 1));
    assert_eq!(loss(&noisy, 1), loss(&noisy, 1));
    assert_ne!(
        loss(&noisy, 2) - loss(&plain, 2),
        loss(&noisy, 1) - loss(&plain, 1)
    );
    let chunk = |m: &GeomVla| m.step(&obs, 5).unwrap().actions;
    assert_eq!(chunk(&noisy), chunk(&plain));
}
