//! How much a prediction moves when it is asked again another way: the spread of the action
//! chunk over flow-noise seeds, and the shift of the trajectories and the chunk under another
//! instruction (the paper's instruction-swap test, on one frame) or from another checkpoint.

use crate::debug_frame::{DebugFrame, EePathStep, PolicyFrame};
use nalgebra::Vector3;

/// Spread of the predicted chunk over the frame's seed samples (the prediction and its
/// alternatives with the frame's own instruction).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkSpread {
    /// Chunks compared.
    pub samples: usize,
    /// RMS distance of the samples' last end-effector positions from their mean, metres
    /// (first arm).
    pub last_step_m: f64,
}

/// How far one prediction is from another on the same frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shift {
    /// Mean distance between the two predictions' trajectory endpoints, over anchors both
    /// predicted, metres.
    pub endpoint_m: f64,
    /// Distance between the two chunks' last end-effector positions (first arm), metres.
    pub chunk_end_m: f64,
}

/// The chunk spread over seeds, when the frame holds at least two samples of its own
/// instruction.
pub fn chunk_spread(frame: &DebugFrame) -> Option<ChunkSpread> {
    let main = frame.prediction.as_ref()?;
    let ends: Vec<Vector3<f64>> = std::iter::once(main)
        .chain(
            frame
                .alternatives
                .iter()
                .filter(|a| a.instruction.is_none() && a.checkpoint.is_none())
                .map(|a| &a.prediction),
        )
        .filter_map(last_position)
        .collect();
    if ends.len() < 2 {
        return None;
    }
    let n = ends.len() as f64;
    let mean = ends.iter().sum::<Vector3<f64>>() / n;
    let var = ends.iter().map(|e| (e - mean).norm_squared()).sum::<f64>() / n;
    Some(ChunkSpread {
        samples: ends.len(),
        last_step_m: var.sqrt(),
    })
}

/// The shift under the first alternative asked with another instruction, with that
/// instruction.
pub fn instruction_shift(frame: &DebugFrame) -> Option<(&str, Shift)> {
    let main = frame.prediction.as_ref()?;
    let other = frame
        .alternatives
        .iter()
        .find(|a| a.instruction.is_some())?;
    Some((
        other.instruction.as_deref().unwrap_or_default(),
        shift(main, &other.prediction),
    ))
}

/// Trajectory endpoints and chunk ends of `b` against `a` (NaN where they share none).
pub fn shift(a: &PolicyFrame, b: &PolicyFrame) -> Shift {
    let (mut sum, mut n) = (0.0, 0usize);
    for (ta, tb) in a.trajectories.iter().zip(&b.trajectories) {
        if let (Some(ea), Some(eb)) = (ta.last(), tb.last()) {
            sum += (Vector3::from(*ea) - Vector3::from(*eb)).norm() as f64;
            n += 1;
        }
    }
    Shift {
        endpoint_m: if n == 0 { f64::NAN } else { sum / n as f64 },
        chunk_end_m: match (last_position(a), last_position(b)) {
            (Some(a), Some(b)) => (a - b).norm(),
            _ => f64::NAN,
        },
    }
}

fn last_position(p: &PolicyFrame) -> Option<Vector3<f64>> {
    p.actions
        .first()
        .and_then(|arm| arm.last())
        .map(|s: &EePathStep| s.pose.translation.vector)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::debug_frame::AlternativePrediction;
    use nalgebra::Isometry3;

    fn chunk_ending_at(x: f64) -> PolicyFrame {
        PolicyFrame {
            actions: vec![vec![
                EePathStep {
                    pose: Isometry3::translation(0.0, 0.0, 0.0),
                    gripper_open: 1.0,
                },
                EePathStep {
                    pose: Isometry3::translation(x, 0.0, 0.0),
                    gripper_open: 1.0,
                },
            ]],
            trajectories: vec![vec![[0.0; 3], [x as f32, 0.0, 0.0]], Vec::new()],
            ..PolicyFrame::default()
        }
    }

    fn alternative(x: f64, instruction: Option<&str>) -> AlternativePrediction {
        AlternativePrediction {
            seed: 1,
            instruction: instruction.map(str::to_string),
            checkpoint: None,
            prediction: chunk_ending_at(x),
        }
    }

    #[test]
    fn the_spread_is_the_rms_distance_of_the_chunk_ends_from_their_mean() {
        let mut f = DebugFrame {
            prediction: Some(chunk_ending_at(0.0)),
            ..DebugFrame::default()
        };
        assert_eq!(chunk_spread(&f), None);
        // Another instruction's or checkpoint's chunk is not a seed sample.
        let mut other_checkpoint = alternative(7.0, None);
        other_checkpoint.checkpoint = Some("runs/wo".into());
        f.alternatives = vec![
            alternative(0.02, None),
            alternative(5.0, Some("other")),
            other_checkpoint,
        ];
        let s = chunk_spread(&f).unwrap();
        assert_eq!(s.samples, 2);
        assert!((s.last_step_m - 0.01).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn the_instruction_shift_compares_endpoints_both_predicted() {
        let mut f = DebugFrame {
            prediction: Some(chunk_ending_at(0.0)),
            alternatives: vec![alternative(0.3, None)],
            ..DebugFrame::default()
        };
        assert!(instruction_shift(&f).is_none());
        f.alternatives
            .push(alternative(0.05, Some("stack the blue block")));
        let (text, s) = instruction_shift(&f).unwrap();
        assert_eq!(text, "stack the blue block");
        // One anchor has a trajectory in both, the other in neither.
        assert!((s.endpoint_m - 0.05).abs() < 1e-6, "{s:?}");
        assert!((s.chunk_end_m - 0.05).abs() < 1e-12, "{s:?}");
    }
}
