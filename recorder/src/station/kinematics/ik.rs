//! Damped-least-squares inverse kinematics of the tool centre point, within joint limits.

use super::ArmModel;
use crate::station::arm::ARM_JOINTS;
use nalgebra::{Isometry3, Matrix6, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

/// Settings of [`ArmModel::solve_ik`].
#[derive(Clone, Copy, Debug)]
pub struct IkOptions {
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Converged when the position error is below this (m)…
    pub position_tolerance: f64,
    /// …and the rotation error below this (rad).
    pub rotation_tolerance: f64,
    /// Damping λ of `Jᵀ(JJᵀ + λ²I)⁻¹` far from the target; it shrinks with the error,
    /// λ·max(`damping_floor`, min(1, 10·|e|)), so the last iterations converge like Gauss–Newton.
    pub damping: f64,
    /// Fraction of `damping` kept however small the error: 1 for constant damping (steady
    /// tracking near singular wrist poses), 0 for the most precise solutions.
    pub damping_floor: f64,
    /// Largest joint change per iteration (rad).
    pub max_step: f64,
    /// Extra attempts from seeded random configurations when the given seed fails.
    pub restarts: usize,
    /// Seed of those restarts.
    pub rng_seed: u64,
    /// Narrower joint bounds `(lower, upper)` than the URDF's, e.g. to keep a tracker on one
    /// branch of the wrist; intersected with the URDF limits.
    pub joint_bounds: Option<([f64; ARM_JOINTS], [f64; ARM_JOINTS])>,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 300,
            position_tolerance: 2e-5,
            rotation_tolerance: 2e-4,
            damping: 0.03,
            damping_floor: 0.0,
            max_step: 0.3,
            restarts: 40,
            rng_seed: 7,
            joint_bounds: None,
        }
    }
}

/// IK failure with the best residual found.
#[derive(Debug, Error, Clone, Copy, PartialEq)]
#[error(
    "no joint solution within limits reaches the pose: best error {position_error_m:.4} m, {rotation_error_rad:.4} rad"
)]
pub struct IkError {
    pub position_error_m: f64,
    pub rotation_error_rad: f64,
    /// The joint angles (within limits) that came closest.
    pub best: [f64; ARM_JOINTS],
}

fn pose_error(model: &ArmModel, q: &[f64; ARM_JOINTS], target: &Isometry3<f64>) -> Vector6<f64> {
    let current = model.ee_pose(q);
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

impl ArmModel {
    /// Joint angles whose tool pose is `target` (T_base_ee), starting from `seed`, then from
    /// seeded random configurations. Every iterate is clamped to the joint limits.
    pub fn solve_ik(
        &self,
        target: &Isometry3<f64>,
        seed: &[f64; ARM_JOINTS],
        opts: &IkOptions,
    ) -> Result<[f64; ARM_JOINTS], IkError> {
        let (mut lower, mut upper) = self.arm_limits();
        if let Some((lo, hi)) = opts.joint_bounds {
            for i in 0..ARM_JOINTS {
                lower[i] = lower[i].max(lo[i]);
                upper[i] = upper[i].min(hi[i]);
            }
        }
        let clamp = |q: [f64; ARM_JOINTS]| -> [f64; ARM_JOINTS] {
            std::array::from_fn(|i| q[i].clamp(lower[i], upper[i]))
        };
        let mut rng = ChaCha8Rng::seed_from_u64(opts.rng_seed);
        let mut best = IkError {
            position_error_m: f64::INFINITY,
            rotation_error_rad: f64::INFINITY,
            best: clamp(*seed),
        };
        for attempt in 0..=opts.restarts {
            let mut q = if attempt == 0 {
                clamp(*seed)
            } else {
                std::array::from_fn(|i| {
                    let (lo, hi) = (
                        lower[i].max(-std::f64::consts::PI),
                        upper[i].min(std::f64::consts::PI),
                    );
                    rng.random_range(lo..hi)
                })
            };
            for _ in 0..opts.max_iterations {
                let e = pose_error(self, &q, target);
                let (ep, er) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
                if ep < best.position_error_m + 1e-12 && er < best.rotation_error_rad + 1e-12
                    || ep + er < best.position_error_m + best.rotation_error_rad
                {
                    best = IkError {
                        position_error_m: ep,
                        rotation_error_rad: er,
                        best: q,
                    };
                }
                if ep < opts.position_tolerance && er < opts.rotation_tolerance {
                    return Ok(q);
                }
                let j = self.jacobian(&q);
                let lambda = opts.damping * (10.0 * e.norm()).min(1.0).max(opts.damping_floor);
                let jjt: Matrix6<f64> = &j * j.transpose() + Matrix6::identity() * lambda.powi(2);
                let Some(inv) = jjt.try_inverse() else { break };
                let dq = j.transpose() * (inv * e);
                let scale = (opts.max_step / dq.amax()).min(1.0);
                q = clamp(std::array::from_fn(|i| q[i] + dq[i] * scale));
            }
        }
        Err(best)
    }
}
