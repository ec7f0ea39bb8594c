//! Temporal ensembling of action chunks (ACT, Zhao et al. 2023): the policy is queried more
//! often than a chunk lasts, and the command for a control step is the weighted mean of every
//! stored chunk's prediction for that step, with weight `exp(−m·i)` for the `i`-th prediction
//! counted from the oldest. A larger `m` follows new chunks faster; `m = 0` is a plain mean.
//!
//! Positions and gripper openness are averaged as numbers; rotations by the normalised
//! weighted sum of sign-aligned unit quaternions, which is the weighted mean rotation to
//! second order for the nearby rotations that overlapping chunks predict.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::debug_frame::EePathStep;

/// The chunks still covering the present step, oldest first.
#[derive(Clone, Debug)]
pub struct TemporalEnsemble {
    decay: f64,
    /// `(control step of chunk step 0, chunk)`.
    chunks: VecDeque<(usize, Vec<EePathStep>)>,
}

impl TemporalEnsemble {
    /// An empty ensemble weighting the `i`-th oldest prediction by `exp(−decay·i)`.
    pub fn new(decay: f64) -> Self {
        Self {
            decay,
            chunks: VecDeque::new(),
        }
    }

    /// Adds the chunk the policy predicted at control step `start` (its step `j` is the
    /// command for control step `start + j`).
    pub fn push(&mut self, start: usize, chunk: Vec<EePathStep>) {
        if !chunk.is_empty() {
            self.chunks.push_back((start, chunk));
        }
    }

    /// Number of chunks kept.
    pub fn len(&self) -> usize {
        self.chunks.len()
    }

    /// Whether no chunk is kept.
    pub fn is_empty(&self) -> bool {
        self.chunks.is_empty()
    }

    /// The command for control step `step`: the weighted mean of the stored predictions for
    /// it, oldest first; `None` when no chunk covers it. Chunks that end before `step` are
    /// dropped.
    pub fn action(&mut self, step: usize) -> Option<EePathStep> {
        while let Some((start, chunk)) = self.chunks.front() {
            if start + chunk.len() <= step {
                self.chunks.pop_front();
            } else {
                break;
            }
        }
        let predictions: Vec<&EePathStep> = self
            .chunks
            .iter()
            .filter(|(start, _)| *start <= step)
            .filter_map(|(start, chunk)| chunk.get(step - start))
            .collect();
        let first = predictions.first()?;
        let reference = first.pose.rotation.into_inner();
        let mut total = 0.0;
        let mut position = Vector3::zeros();
        let mut rotation = Quaternion::new(0.0, 0.0, 0.0, 0.0);
        let mut gripper = 0.0;
        for (i, p) in predictions.iter().enumerate() {
            let w = (-self.decay * i as f64).exp();
            total += w;
            position += p.pose.translation.vector * w;
            let q = p.pose.rotation.into_inner();
            // q and −q are the same rotation: add the one on the reference's side.
            let q = if q.dot(&reference) < 0.0 { -q } else { q };
            rotation += q * w;
            gripper += p.gripper_open * w;
        }
        Some(EePathStep {
            pose: Isometry3::from_parts(
                Translation3::from(position / total),
                UnitQuaternion::from_quaternion(rotation),
            ),
            gripper_open: gripper / total,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(x: f64, yaw: f64, gripper: f64) -> EePathStep {
        EePathStep {
            pose: Isometry3::new(Vector3::new(x, 0.2, 0.1), Vector3::z() * yaw),
            gripper_open: gripper,
        }
    }

    fn chunk(x0: f64, len: usize) -> Vec<EePathStep> {
        (0..len).map(|j| step(x0 + j as f64, 0.0, 1.0)).collect()
    }

    #[test]
    fn one_chunk_is_executed_as_predicted() {
        let mut e = TemporalEnsemble::new(0.01);
        let c: Vec<EePathStep> = (0..4)
            .map(|j| step(j as f64, 0.1 * j as f64, 0.5))
            .collect();
        e.push(10, c.clone());
        assert_eq!(e.action(9), None);
        for (j, expected) in c.iter().enumerate() {
            let got = e.action(10 + j).unwrap();
            assert!(
                (got.pose.translation.vector - expected.pose.translation.vector).norm() < 1e-12
            );
            assert!(got.pose.rotation.angle_to(&expected.pose.rotation) < 1e-12);
            assert_eq!(got.gripper_open, expected.gripper_open);
        }
        assert_eq!(e.action(14), None);
        assert!(e.is_empty(), "a chunk that has ended is dropped");
    }

    #[test]
    fn overlapping_chunks_are_weighted_oldest_first() {
        let m = 0.5;
        let mut e = TemporalEnsemble::new(m);
        e.push(0, chunk(0.0, 4)); // predicts x = 2 for step 2
        e.push(1, chunk(10.0, 4)); // predicts x = 11 for step 2
        e.push(2, chunk(20.0, 4)); // predicts x = 20 for step 2
        let w = [1.0, (-m).exp(), (-2.0 * m).exp()];
        let expected = (2.0 * w[0] + 11.0 * w[1] + 20.0 * w[2]) / (w[0] + w[1] + w[2]);
        assert!((e.action(2).unwrap().pose.translation.x - expected).abs() < 1e-12);
        // Step 4: the first chunk has ended; the other two remain, re-weighted from the oldest.
        let expected = (13.0 + 22.0 * (-m).exp()) / (1.0 + (-m).exp());
        assert!((e.action(4).unwrap().pose.translation.x - expected).abs() < 1e-12);
        assert_eq!(e.len(), 2);
    }

    #[test]
    fn rotations_and_grippers_average() {
        let mut e = TemporalEnsemble::new(0.0);
        e.push(0, vec![step(0.0, 0.2, 1.0)]);
        e.push(0, vec![step(0.0, 0.6, 0.0)]);
        let got = e.action(0).unwrap();
        let expected = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4);
        assert!(got.pose.rotation.angle_to(&expected) < 1e-12);
        assert!((got.gripper_open - 0.5).abs() < 1e-12);
        // The same rotation written as −q does not cancel out.
        let mut e = TemporalEnsemble::new(0.0);
        let a = step(0.0, 0.3, 1.0);
        let mut b = a;
        b.pose.rotation = UnitQuaternion::new_unchecked(-a.pose.rotation.into_inner());
        e.push(0, vec![a]);
        e.push(0, vec![b]);
        assert!(
            e.action(0)
                .unwrap()
                .pose
                .rotation
                .angle_to(&a.pose.rotation)
                < 1e-12
        );
    }
}
