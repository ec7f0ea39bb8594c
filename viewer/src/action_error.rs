//! A predicted action chunk against what the demonstrator actually did next.

use crate::debug_frame::{ActionError, EePathStep};

/// Mean translation, rotation (geodesic angle) and gripper error of `predicted[arm][step]`
/// against `recorded[arm][step]` over the steps both have; `None` when they share none.
pub fn action_error(
    predicted: &[Vec<EePathStep>],
    recorded: &[Vec<EePathStep>],
) -> Option<ActionError> {
    let mut e = ActionError::default();
    for (p_arm, r_arm) in predicted.iter().zip(recorded) {
        for (p, r) in p_arm.iter().zip(r_arm) {
            e.translation_m += (p.pose.translation.vector - r.pose.translation.vector).norm();
            e.rotation_deg += p.pose.rotation.angle_to(&r.pose.rotation).to_degrees();
            e.gripper += (p.gripper_open - r.gripper_open).abs();
            e.steps += 1;
        }
    }
    if e.steps == 0 {
        return None;
    }
    let n = e.steps as f64;
    e.translation_m /= n;
    e.rotation_deg /= n;
    e.gripper /= n;
    Some(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Vector3};

    fn step(x: f64, yaw: f64, g: f64) -> EePathStep {
        EePathStep {
            pose: Isometry3::new(Vector3::new(x, 0.0, 0.0), Vector3::z() * yaw),
            gripper_open: g,
        }
    }

    #[test]
    fn errors_are_means_over_shared_steps() {
        let p = vec![vec![
            step(0.0, 0.0, 1.0),
            step(0.1, 0.2, 0.0),
            step(9.0, 0.0, 0.0),
        ]];
        let r = vec![vec![step(0.02, 0.0, 1.0), step(0.1, 0.0, 0.5)]];
        let e = action_error(&p, &r).unwrap();
        assert_eq!(e.steps, 2);
        assert!((e.translation_m - 0.01).abs() < 1e-12);
        assert!((e.rotation_deg - 0.1f64.to_degrees()).abs() < 1e-9);
        assert!((e.gripper - 0.25).abs() < 1e-12);
        assert!(action_error(&p, &[vec![]]).is_none());
    }
}
