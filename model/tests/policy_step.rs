//! `GeomVla::step` on the tiny preset: shapes, determinism, every ablation, the joint-angle
//! head, the arbitrary-frame consistency and the observation errors.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use candle_core::Device;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::{Ablation, GeomVlaConfig};
use geomvla_model::policy::{
    GeomVla, Prediction, StepOptions, parameter_counts, transform_observation,
};
use nalgebra::Isometry3;
use policy_common::tiny_observation;

fn model(cfg: &GeomVlaConfig, seed: u64) -> GeomVla {
    random_weights(cfg, seed, &Device::Cpu).expect("build").0
}

fn max_pose_gap(a: &Prediction, b: &Prediction) -> f64 {
    let mut gap = 0f64;
    for (x, y) in a.actions.iter().flatten().zip(b.actions.iter().flatten()) {
        gap =
            gap.max((x.ee_pose_base.translation.vector - y.ee_pose_base.translation.vector).norm());
        gap = gap.max(x.ee_pose_base.rotation.angle_to(&y.ee_pose_base.rotation));
        gap = gap.max((x.gripper_open - y.gripper_open).abs());
    }
    gap
}

fn max_point_gap(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|i| (p[i] - q[i]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max)
}

#[test]
fn step_shapes_and_determinism() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let m = model(&cfg, 1);
    let obs = tiny_observation();
    let a = m.step(&obs, 7).unwrap();
    let b = m.step(&obs, 7).unwrap();
    assert_eq!(a.actions, b.actions);
    assert_eq!(a.trajectories, b.trajectories);
    assert_eq!(a.scene_tokens, b.scene_tokens);
    // Skipping the display denoising leaves the actions untouched.
    let quick = m
        .step_with(
            &obs,
            7,
            StepOptions {
                display_trajectories: false,
            },
        )
        .unwrap();
    assert_eq!(quick.actions, a.actions);
    assert!(quick.trajectories.is_empty() && quick.anchors.len() == a.anchors.len());
    let c = m.step(&obs, 8).unwrap();
    assert!(
        max_pose_gap(&a, &c) > 1e-6,
        "a different seed gave the same chunk"
    );

    let h = cfg.action.horizon;
    assert_eq!(a.actions.len(), 1);
    assert_eq!(a.actions[0].len(), h);
    let n = cfg.trajectory.anchor_grid * cfg.trajectory.anchor_grid;
    assert_eq!(a.anchors.len(), n);
    assert_eq!(a.trajectories.len(), n);
    assert!(
        a.trajectories
            .iter()
            .all(|t| t.len() == cfg.trajectory.horizon)
    );
    let g = cfg.florence2.patch_grid();
    assert_eq!(a.scene_tokens.len(), 2 * g * g);
    assert!(a.scene_tokens.iter().any(|t| t.view == 1));
    // Lifted points lie on the table plane z = 0 the synthetic depth describes.
    for t in a.scene_tokens.iter().filter(|t| t.valid_depth) {
        assert!(
            t.position_base[2].abs() < 5e-3,
            "token off the plane: {:?}",
            t.position_base
        );
        assert!(t.feature_norm.is_finite() && t.feature_norm > 0.0);
    }
    for s in &a.actions[0] {
        assert!(
            s.ee_pose_base
                .translation
                .vector
                .iter()
                .all(|v| v.is_finite())
        );
        assert!((0.0..=1.0).contains(&s.gripper_open));
    }
    assert!(a.tokenizer.contains("byte-level"));
    assert!(a.text_tokens > 2);
    let t = a.timings;
    let parts = t.vlm_ms + t.trajectory_ms + t.action_ms + t.display_ms;
    assert!(
        parts <= t.total_ms + 1e-6 && parts > 0.5 * t.total_ms,
        "{t:?}"
    );
    assert!(a.joint_angles.is_none());
}

#[test]
fn every_ablation_runs_and_joint_angles_come_out_per_arm_and_step() {
    let base = GeomVlaConfig::preset("tiny").unwrap().with_joint_angles();
    let obs = tiny_observation();
    for ab in Ablation::all() {
        let cfg = base.clone().with_ablation(ab);
        let p = model(&cfg, 2)
            .step(&obs, 3)
            .unwrap_or_else(|e| panic!("{}: {e}", ab.name()));
        let q = p.joint_angles.as_ref().expect("joint angles");
        assert_eq!((q.len(), q[0].len()), (1, cfg.action.horizon));
        assert!(
            q.iter().flatten().flatten().all(|v| v.is_finite()),
            "{}",
            ab.name()
        );
        let counts = parameter_counts(&cfg).unwrap();
        let has = |m: &str| counts.iter().any(|(k, _)| k == m);
        if ab == Ablation::WithoutMotion {
            assert!(p.trajectories.is_empty() && p.anchors.is_empty());
            assert!(!has("trajectory") && !has("motion"));
        } else {
            assert_eq!(p.trajectories.len(), 16, "{}", ab.name());
            assert!(
                p.trajectories
                    .iter()
                    .flatten()
                    .flatten()
                    .all(|v| v.is_finite()),
                "{}",
                ab.name()
            );
            assert!(has("trajectory") && has("motion"));
        }
        assert!(has("florence2") && has("action") && has("joint"));
    }
}

#[test]
fn parameter_counts_match_the_weights_built() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap().with_joint_angles();
    let (_, tensors) = random_weights(&cfg, 0, &Device::Cpu).unwrap();
    let total: usize = tensors.values().map(|t| t.elem_count()).sum();
    let counts = parameter_counts(&cfg).unwrap();
    assert_eq!(counts.iter().map(|(_, n)| n).sum::<usize>(), total);
    let names: Vec<&str> = counts.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        names,
        ["florence2", "trajectory", "motion", "action", "joint"]
    );
    // The paper-size presets are counted without allocating them.
    let rw = parameter_counts(&GeomVlaConfig::preset("real_world").unwrap()).unwrap();
    let action = rw.iter().find(|(k, _)| k == "action").unwrap().1;
    // 16 blocks of 2 attentions (4·(256²+256)) + FFN (2·256·1024 + 1024 + 256) + adaLN (256·512 + 512).
    let per_block =
        2 * 4 * (256 * 256 + 256) + (2 * 256 * 1024 + 1024 + 256) + (256 * 512 + 512) + 4 * 256;
    assert!(
        action > 16 * per_block && action < 16 * per_block + 2_000_000,
        "{action}"
    );
}

#[test]
fn arbitrary_frame_maps_scene_motion_and_action_back_consistently() {
    let base = GeomVlaConfig::preset("tiny").unwrap();
    let Ablation::ArbitraryFrame { translation, rpy } = Ablation::ARBITRARY_FRAME else {
        unreachable!()
    };
    let arb_cfg = base.clone().with_ablation(Ablation::ARBITRARY_FRAME);
    // Same seed and same module set: identical weights.
    let arb = model(&arb_cfg, 4);
    let full = model(&base, 4);
    let obs = tiny_observation();
    let t = geomvla_model::policy::arbitrary_frame(translation, rpy);
    let p_arb = arb.step(&obs, 9).unwrap();
    let p_moved = full.step(&transform_observation(&obs, &t), 9).unwrap();
    let back = p_moved.map_frame(&t.inverse());
    assert!(max_pose_gap(&p_arb, &back) < 1e-9);
    assert!(max_point_gap(&p_arb.anchors, &back.anchors) < 1e-9);
    // Outputs come back in the base frame: the lifted scene and the anchors agree with the
    // base-frame model's (lifting commutes with rigid motions) up to f32 rounding.
    let p_full = full.step(&obs, 9).unwrap();
    let pts = |p: &Prediction| {
        p.scene_tokens
            .iter()
            .map(|s| s.position_base)
            .collect::<Vec<_>>()
    };
    assert!(max_point_gap(&pts(&p_arb), &pts(&p_full)) < 1e-5);
    assert!(max_point_gap(&p_arb.anchors, &p_full.anchors) < 1e-5);
    // ... while the actions differ: the frame the model reasons in matters.
    assert!(max_pose_gap(&p_arb, &p_full) > 1e-4);
    let _ = Isometry3::<f64>::identity();
}

#[test]
fn bad_observations_give_clear_errors() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let m = model(&cfg, 5);
    let good = tiny_observation();

    let mut o = good.clone();
    o.views.pop();
    let e = m.step(&o, 0).unwrap_err().to_string();
    assert!(
        e.contains("1 camera views") && e.contains("front, wrist"),
        "{e}"
    );

    let mut o = good.clone();
    o.proprio.push(o.proprio[0].clone());
    let e = m.step(&o, 0).unwrap_err().to_string();
    assert!(e.contains("2 arms") && e.contains("controls 1"), "{e}");

    let mut o = good.clone();
    o.views[1].rgb.truncate(10);
    let e = m.step(&o, 0).unwrap_err().to_string();
    assert!(e.contains("wrist") && e.contains("rgb"), "{e}");

    let mut o = good.clone();
    o.views[0].fx = 0.0;
    let e = m.step(&o, 0).unwrap_err().to_string();
    assert!(e.contains("front") && e.contains("fx"), "{e}");

    let mut o = good.clone();
    o.views[1] = policy_common::view("wrist", 4, 4, o.views[1].t_base_cam);
    let e = m.step(&o, 0).unwrap_err().to_string();
    assert!(e.contains("wrist") && e.contains("4x4"), "{e}");

    // One view without depth is left out (tests/policy_missing_depth.rs); all of them is an
    // error.
    let mut o = good;
    for v in &mut o.views {
        v.depth_m.iter_mut().for_each(|d| *d = 0.0);
    }
    let e = m.step(&o, 0).unwrap_err().to_string();
    assert!(e.contains("front, wrist") && e.contains("depth"), "{e}");
}

/// Florence-2's last stage at twice the resolution: twice the patch grid per side, four times
/// the scene tokens per view, each lifted from its own quarter of the pixels; the step runs.
#[test]
fn a_fine_last_stage_doubles_the_patch_grid() {
    let mut cfg = GeomVlaConfig::preset("tiny").unwrap();
    let coarse = cfg.florence2.patch_grid();
    cfg.florence2 = cfg.florence2.with_fine_last_stage();
    let g = cfg.florence2.patch_grid();
    assert_eq!(g, 2 * coarse);
    let p = model(&cfg, 1).step(&tiny_observation(), 3).unwrap();
    assert_eq!(p.scene_tokens.len(), 2 * g * g);
    let mut positions: Vec<[u64; 3]> = p
        .scene_tokens
        .iter()
        .filter(|t| t.view == 0 && t.valid_depth)
        .map(|t| t.position_base.map(|v| v.to_bits()))
        .collect();
    let n = positions.len();
    positions.sort();
    positions.dedup();
    assert!(
        n > g * g / 2 && positions.len() == n,
        "{n} tokens, {} distinct",
        positions.len()
    );
    // Applying it again changes nothing: the stage is already fine.
    assert_eq!(cfg.florence2.clone().with_fine_last_stage(), cfg.florence2);
}
