//! `geomvla eval views`: does the policy look? At the same sample index of held-out episodes
//! (different layouts), the policy predicts once with its own views and once with each other
//! episode's views, its own proprioception and instruction kept. How far that moves the
//! chunk's endpoint, against how far the demonstrations' own displacements differ, says how
//! much of the layout the policy reads from its cameras (the camera analogue of the paper's
//! instruction-swap test).

use anyhow::{Context, Result, bail};
use geomvla_model::policy::Prediction;
use geomvla_model::train::Sample;
use nalgebra::Vector3;
use serde_json::{Value, json};

use crate::commands::eval::{EvalDataArgs, held_out_samples};

/// Where the demonstrated chunk of arm 0 ends, base frame.
fn endpoint(poses: &[nalgebra::Isometry3<f64>]) -> Option<Vector3<f64>> {
    poses.last().map(|p| p.translation.vector)
}

/// Where the predicted chunk of arm 0 ends, base frame.
fn predicted_endpoint(p: &Prediction) -> Option<Vector3<f64>> {
    p.actions
        .first()?
        .last()
        .map(|s| s.ee_pose_base.translation.vector)
}

/// Runs `geomvla eval views`; returns its JSON.
pub fn eval_views(a: &EvalDataArgs) -> Result<Value> {
    let policy = crate::policy_source::policy_or_builtin(a.policy.as_deref())?;
    let ckpt = policy.checkpoint();
    let samples = held_out_samples(&ckpt.config, a)?;
    let mut episodes: Vec<Vec<&Sample>> = Vec::new();
    for s in &samples {
        match episodes.last_mut() {
            Some(e) if e[0].origin.episode == s.origin.episode => e.push(s),
            _ => episodes.push(vec![s]),
        }
    }
    if episodes.len() < 2 {
        bail!(
            "eval views needs at least two held-out episodes (layouts) to swap views between; \
             --data gave {}",
            episodes.len()
        );
    }
    let indices = episodes.iter().map(Vec::len).min().unwrap_or(0);
    let mut rows = Vec::new();
    let (mut own_sum, mut shift_sum, mut demo_sum, mut n) = (0.0, 0.0, 0.0, 0usize);
    for k in 0..indices {
        let (mut own, mut shift, mut demo, mut pairs) = (0.0, 0.0, 0.0, 0usize);
        for (i, ea) in episodes.iter().enumerate() {
            let sa = ea[k];
            let at = || format!("{} frame {}", sa.origin.episode, sa.origin.frame);
            let seed = a.seed + k as u64;
            let pa = ckpt.model.step(&sa.observation, seed).with_context(at)?;
            let (Some(end_a), Some(demo_a)) =
                (predicted_endpoint(&pa), endpoint(&sa.action.poses[0]))
            else {
                continue;
            };
            own += (end_a - demo_a).norm();
            let start_a = sa.observation.proprio[0].ee_pose_base.translation.vector;
            for (j, eb) in episodes.iter().enumerate() {
                if i == j {
                    continue;
                }
                let sb = eb[k];
                let mut swapped = sa.observation.clone();
                swapped.views = sb.observation.views.clone();
                let pb = ckpt.model.step(&swapped, seed).with_context(at)?;
                let end_b = predicted_endpoint(&pb).unwrap_or(end_a);
                shift += (end_b - end_a).norm();
                let start_b = sb.observation.proprio[0].ee_pose_base.translation.vector;
                let demo_b = endpoint(&sb.action.poses[0]).unwrap_or(start_b);
                demo += ((demo_b - start_b) - (demo_a - start_a)).norm();
                pairs += 1;
            }
        }
        if pairs == 0 {
            continue;
        }
        let m = episodes.len() as f64;
        let p = pairs as f64;
        rows.push(json!({
            "index": k,
            "own_endpoint_error_mm": 1e3 * own / m,
            "swapped_endpoint_shift_mm": 1e3 * shift / p,
            "demo_displacement_difference_mm": 1e3 * demo / p,
        }));
        own_sum += own / m;
        shift_sum += shift / p;
        demo_sum += demo / p;
        n += 1;
        eprint!("\rsample index {}/{indices}", k + 1);
    }
    eprintln!();
    let mean = |x: f64| (n > 0).then(|| 1e3 * x / n as f64);
    Ok(json!({
        "policy": policy.dir().display().to_string(),
        "trained": policy.trained(),
        "episodes": episodes.len(),
        "sample_indices": n,
        "frame_stride": a.frame_stride,
        "mean_own_endpoint_error_mm": mean(own_sum),
        "mean_swapped_endpoint_shift_mm": mean(shift_sum),
        "mean_demo_displacement_difference_mm": mean(demo_sum),
        "shift_over_demo_difference": (demo_sum > 0.0).then(|| shift_sum / demo_sum),
        "per_index": rows,
    }))
}
