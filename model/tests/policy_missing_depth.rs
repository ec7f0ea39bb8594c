//! Views and anchors without valid depth (a wrist camera pressed against an object, a camera
//! looking past its range): the step leaves them out, says so, and acts on what it has; only
//! an observation with no depth anywhere is refused. Training follows the same rule.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use candle_core::Device;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::observation::Observation;
use geomvla_model::policy::{ActionTarget, GeomVla, PolicyError, Prediction, StepWarning};
use geomvla_model::trajectory::TrackTarget;
use nalgebra::Translation3;
use policy_common::tiny_observation;

fn model() -> GeomVla {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    random_weights(&cfg, 3, &Device::Cpu).expect("build").0
}

/// The observation with every depth sample of view `v` for which `dead(x, y)` holds set
/// invalid (0).
fn kill_depth(obs: &Observation, v: usize, dead: impl Fn(u32, u32) -> bool) -> Observation {
    let mut out = obs.clone();
    let view = &mut out.views[v];
    for y in 0..view.height {
        for x in 0..view.width {
            if dead(x, y) {
                view.depth_m[(y * view.width + x) as usize] = 0.0;
            }
        }
    }
    out
}

/// The observation with view `v`'s colours inverted.
fn invert_rgb(obs: &Observation, v: usize) -> Observation {
    let mut out = obs.clone();
    for c in &mut out.views[v].rgb {
        *c = 255 - *c;
    }
    out
}

fn chunk(p: &Prediction) -> Vec<f64> {
    p.actions
        .iter()
        .flatten()
        .flat_map(|s| {
            let t = s.ee_pose_base.translation.vector;
            let q = s.ee_pose_base.rotation.coords;
            [t.x, t.y, t.z, q.x, q.y, q.z, q.w, s.gripper_open]
        })
        .collect()
}

fn max_gap(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_view_without_depth_is_left_out_and_reported() {
    let m = model();
    let full = tiny_observation();
    let blind = kill_depth(&full, 1, |_, _| true);
    let p = m
        .step(&blind, 11)
        .expect("a view without depth does not stop the step");
    assert_eq!(p.dropped_views(), vec!["wrist"]);
    assert!(
        p.warnings[0]
            .to_string()
            .contains("`wrist` has no valid depth"),
        "{}",
        p.warnings[0]
    );
    assert!(p.scene_tokens.iter().all(|t| t.view == 0));
    assert_eq!(p.anchors.len(), m.config().trajectory.num_anchors());
    // Nothing of the dropped view reaches the chunk: with other colours it is the same.
    let repainted = m.step(&invert_rgb(&blind, 1), 11).unwrap();
    assert_eq!(chunk(&p), chunk(&repainted));
    // The same seed on the full observation does use the wrist view (so the check above
    // could fail), and reports nothing.
    let seen = m.step(&full, 11).unwrap();
    assert!(seen.warnings.is_empty());
    assert!(max_gap(&chunk(&p), &chunk(&seen)) > 1e-6);
    let repainted_seen = m.step(&invert_rgb(&full, 1), 11).unwrap();
    assert!(max_gap(&chunk(&seen), &chunk(&repainted_seen)) > 1e-6);
}

#[test]
fn anchors_and_tokens_without_depth_take_no_part() {
    let m = model();
    let obs = kill_depth(&tiny_observation(), 0, |x, _| x < 20);
    let p = m.step(&obs, 5).unwrap();
    assert!(p.warnings.is_empty(), "{:?}", p.warnings);
    let n = m.config().trajectory.num_anchors();
    let invalid = p.anchor_valid.iter().filter(|v| !**v).count();
    assert!(
        invalid > n / 4 && invalid < n * 3 / 4,
        "{invalid} of {n} anchors invalid"
    );
    assert_eq!(p.trajectories.len(), n);
    for (valid, t) in p.anchor_valid.iter().zip(&p.trajectories) {
        assert_eq!(
            *valid,
            !t.is_empty(),
            "a trajectory exactly for each valid anchor"
        );
    }
    let front_invalid = p
        .scene_tokens
        .iter()
        .filter(|t| t.view == 0 && !t.valid_depth)
        .count();
    assert!(front_invalid > 0);
    assert!(chunk(&p).iter().all(|v| v.is_finite()));
}

#[test]
fn a_front_view_without_depth_acts_on_the_wrist_view() {
    let m = model();
    let obs = kill_depth(&tiny_observation(), 0, |_, _| true);
    let p = m.step(&obs, 5).unwrap();
    assert_eq!(p.dropped_views(), vec!["front"]);
    let n = m.config().trajectory.num_anchors();
    assert!(
        p.warnings.iter().any(
            |w| matches!(w, StepWarning::AnchorsWithoutDepth { anchors, .. } if *anchors == n)
        )
    );
    assert!(p.anchors.is_empty() && p.trajectories.is_empty());
    assert!(p.scene_tokens.iter().all(|t| t.view == 1));
    assert!(chunk(&p).iter().all(|v| v.is_finite()));
}

#[test]
fn no_depth_in_any_view_is_refused_with_the_reason() {
    let m = model();
    let none = kill_depth(
        &kill_depth(&tiny_observation(), 0, |_, _| true),
        1,
        |_, _| true,
    );
    let err = m.step(&none, 5).unwrap_err();
    assert!(matches!(err, PolicyError::NoDepth { .. }), "{err}");
    assert!(err.to_string().contains("front, wrist"), "{err}");
}

#[test]
fn training_losses_follow_the_same_rule() {
    let m = model();
    let full = tiny_observation();
    let h = m.config().action.horizon;
    let ee = full.proprio[0].ee_pose_base;
    let target = ActionTarget {
        poses: vec![
            (1..=h)
                .map(|k| Translation3::new(0.01 * k as f64, 0.0, 0.0) * ee)
                .collect(),
        ],
        gripper_open: vec![vec![1.0; h]],
        joints: Vec::new(),
    };
    let blind = kill_depth(&full, 1, |_, _| true);
    let loss = |o: &Observation| {
        m.action_loss(o, &target, 9)
            .unwrap()
            .total
            .to_scalar::<f32>()
            .unwrap()
    };
    assert_eq!(loss(&blind), loss(&invert_rgb(&blind, 1)));
    assert_ne!(loss(&blind), loss(&full));
    // Stage one on a front view without depth has nothing to learn: a constant 0.
    let tcfg = &m.config().trajectory;
    let (n, th) = (tcfg.num_anchors(), tcfg.horizon);
    let tracks = TrackTarget {
        anchors: n,
        horizon: th,
        increments: vec![[0.01, 0.0, 0.0]; n * th],
        mask: vec![1.0; n * th],
    };
    let dark_front = kill_depth(&full, 0, |_, _| true);
    let l = m.trajectory_loss(&dark_front, &tracks, 9).unwrap();
    assert_eq!(l.to_scalar::<f32>().unwrap(), 0.0);
    assert!(
        m.trajectory_loss(&full, &tracks, 9)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            > 0.0
    );
}
