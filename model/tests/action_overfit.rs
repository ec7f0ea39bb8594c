//! The action denoiser tells the steps of its chunk apart: overfitting the `tiny` policy on
//! one observation whose demonstrated chunk moves 2 cm per step along x and −z and opens then
//! closes the gripper learns every step (the defect this guards against: with a step
//! embedding 50× smaller than the action projection, the BCE stayed at ln 2 and every step's
//! open probability near 0.5). The model carries the joint-angle denoiser of GeomVLA-JA,
//! trained by the same loss on the demonstrated joints, which must learn its chunk too.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use candle_core::Device;
use geomvla_model::action::ActionNormalizer;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::policy::ActionTarget;
use geomvla_model::train::{Sample, SampleOrigin, Stage, TrainOptions, Trainer};
use nalgebra::Translation3;
use policy_common::tiny_observation;

#[test]
fn overfitting_one_chunk_learns_every_step() {
    let obs = tiny_observation();
    let ee = obs.proprio[0].ee_pose_base;
    let mut cfg = GeomVlaConfig::preset("tiny").unwrap().with_joint_angles();
    let h = cfg.action.horizon;
    let poses: Vec<_> = (1..=h)
        .map(|k| Translation3::new(0.02 * k as f64, 0.0, -0.02 * k as f64) * ee)
        .collect();
    let gripper: Vec<f64> = (0..h).map(|k| if k < h / 2 { 1.0 } else { 0.0 }).collect();
    // Joint targets 0.1 rad apart per step on the waist and elbow.
    let joints: Vec<[f64; 7]> = (0..h)
        .map(|k| {
            let f = k as f64;
            [0.1 * f, -0.5, 0.8 - 0.1 * f, 0.0, 0.3, 0.0, 0.9]
        })
        .collect();
    // The normaliser a training split of this one chunk would give.
    let ts: Vec<_> = poses.iter().map(|p| p.translation.vector).collect();
    cfg.action.normalizer = ActionNormalizer::from_translations(&ts).unwrap();
    let sample = Sample {
        origin: SampleOrigin {
            episode: "synthetic".into(),
            frame: 0,
        },
        observation: obs.clone(),
        action: ActionTarget {
            poses: vec![poses.clone()],
            gripper_open: vec![gripper.clone()],
            joints: vec![joints.clone()],
        },
        tracks: None,
        patch_labels: None,
    };
    let (_, init) = random_weights(&cfg, 5, &Device::Cpu).unwrap();
    let options = TrainOptions {
        stage: Stage::Policy,
        steps: 500,
        batch_size: 1,
        grad_accum: 1,
        lr: 3e-3,
        warmup: 10,
        lr_floor: 0.1,
        weight_decay: 0.0,
        clip_norm: 1.0,
        seed: 0,
        checkpoint_every: 0,
        freeze_vlm: true,
        proprio_noise_m: 0.0,
        frozen_vision_stages: 0,
        frozen_trajectory: false,
        feature_noise: 0.0,
    };
    let mut trainer = Trainer::new(cfg, &init, options, false, &Device::Cpu).unwrap();
    let samples = [sample];
    let joint_error = |p: &geomvla_model::policy::Prediction| -> f64 {
        let q = &p.joint_angles.as_ref().expect("GeomVLA-JA predicts joints")[0];
        let n = (q.len() * 7) as f64;
        q.iter()
            .zip(&joints)
            .map(|(got, want)| (0..7).map(|j| (got[j] - want[j]).abs()).sum::<f64>())
            .sum::<f64>()
            / n
    };
    let before = joint_error(&trainer.model().step(&obs, 99).unwrap());
    let mut joint_losses = Vec::new();
    let mut first_bce = None;
    let mut last = None;
    for _ in 0..500 {
        let r = trainer.train_step(&samples).unwrap();
        first_bce.get_or_insert(r.bce);
        joint_losses.push(r.joint);
        last = Some(r);
    }
    let last = last.unwrap();
    let p = trainer.model().step(&obs, 99).unwrap();
    let open: Vec<f64> = p.actions[0].iter().map(|a| a.gripper_open).collect();
    let err_mm: Vec<f64> = p.actions[0]
        .iter()
        .zip(&poses)
        .map(|(a, t)| (a.ee_pose_base.translation.vector - t.translation.vector).norm() * 1e3)
        .collect();
    for (k, (&o, &g)) in open.iter().zip(&gripper).enumerate() {
        assert_eq!(
            o > 0.5,
            g > 0.5,
            "step {k}: open {o:.2} for target {g} ({open:?})"
        );
    }
    assert!(
        last.bce < 0.1,
        "gripper BCE {} (first {first_bce:?})",
        last.bce
    );
    for (k, e) in err_mm.iter().enumerate() {
        assert!(*e < 25.0, "step {k} is {e:.1} mm off ({err_mm:?})");
    }
    // Flow losses of single samples are noisy (one flow time each): compare means.
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (early, late) = (mean(&joint_losses[..10]), mean(&joint_losses[450..]));
    assert!(
        late < early / 5.0,
        "joint loss {early:.3} over the first 10 steps, {late:.3} over the last 50"
    );
    let after = joint_error(&p);
    eprintln!("joint loss {early:.3} -> {late:.3}; mean joint error {before:.3} -> {after:.3} rad");
    assert!(
        after < before / 4.0,
        "mean joint error {before:.3} rad untrained, {after:.3} rad trained"
    );
    // The chunk really moves: first to last step as demonstrated (8.5 cm), within 2 cm.
    let span = (p.actions[0][h - 1].ee_pose_base.translation.vector
        - p.actions[0][0].ee_pose_base.translation.vector)
        .norm();
    let want = (poses[h - 1].translation.vector - poses[0].translation.vector).norm();
    assert!(
        (span - want).abs() < 0.02,
        "span {span:.3} m vs {want:.3} m"
    );
}
