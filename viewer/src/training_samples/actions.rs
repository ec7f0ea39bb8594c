//! Proprioception and the demonstrated action chunk from the measured follower joints: the
//! end-effector pose by forward kinematics in the station base frame, the gripper openness,
//! and the joint angles themselves (the joint-angle denoiser's targets).

use geomvla_model::observation::ArmProprio;
use geomvla_model::policy::ActionTarget;

use crate::episode_source::EpisodeSource;
use crate::observation::arm_proprio;

/// One arm at one step: its proprioception and measured joint angles (waist … gripper).
type ArmState = (ArmProprio, [f64; 7]);

/// Per arm and step, the follower's proprioception and joint angles; a step where an arm's
/// joint state is missing holds the last one before it.
pub(super) struct ArmSeries {
    /// `[arm][step]`; `None` before the arm's first joint state.
    states: Vec<Vec<Option<ArmState>>>,
}

impl ArmSeries {
    /// The first `arms` episode arms of `source`, step by step. An arm missing from the station
    /// is an error message naming it.
    pub fn new(source: &EpisodeSource, arms: usize) -> Result<Self, String> {
        let meta = source.meta();
        let station = source.station();
        if meta.arms.len() < arms {
            return Err(format!(
                "the model controls {arms} arm(s); the episode has {} ([{}])",
                meta.arms.len(),
                meta.arms.join(", ")
            ));
        }
        let states = meta.arms[..arms]
            .iter()
            .map(|name| {
                let cfg = station
                    .arms
                    .iter()
                    .find(|c| &c.name == name)
                    .ok_or_else(|| format!("arm `{name}` is not in the station config"))?;
                let mut last: Option<ArmState> = None;
                Ok((0..source.len())
                    .map(|i| {
                        if let Some(a) = source.step(i).arms.iter().find(|a| &a.arm == name) {
                            let q = a.follower.position;
                            last = Some((arm_proprio(cfg, &q), q));
                        }
                        last.clone()
                    })
                    .collect())
            })
            .collect::<Result<Vec<Vec<_>>, String>>()?;
        Ok(Self { states })
    }

    /// Every arm's proprioception at step `i`; an arm without a joint state at or before `i`
    /// is an error message.
    pub fn proprio(&self, i: usize) -> Result<Vec<ArmProprio>, String> {
        self.states
            .iter()
            .enumerate()
            .map(|(arm, s)| {
                s.get(i).cloned().flatten().map(|(p, _)| p).ok_or_else(|| {
                    format!("arm {arm} has no follower joint state at or before step {i}")
                })
            })
            .collect()
    }

    /// The chunk after step `i`: per arm, the poses of steps `i+1 ..= i+horizon`, the
    /// gripper binarised (1 open when its openness is at least ½, else 0) and the measured
    /// joint angles. Past the episode's last step the arm holds its last state. Call after
    /// [`Self::proprio`] succeeded for `i`.
    pub fn target(&self, i: usize, horizon: usize) -> ActionTarget {
        let mut poses = Vec::with_capacity(self.states.len());
        let mut gripper_open = Vec::with_capacity(self.states.len());
        let mut joints = Vec::with_capacity(self.states.len());
        for s in &self.states {
            let last = s.len().saturating_sub(1);
            let chunk: Vec<&ArmState> = (1..=horizon)
                .filter_map(|k| s.get((i + k).min(last))?.as_ref())
                .collect();
            poses.push(chunk.iter().map(|(p, _)| p.ee_pose_base).collect());
            gripper_open.push(
                chunk
                    .iter()
                    .map(|(p, _)| if p.gripper_open >= 0.5 { 1.0 } else { 0.0 })
                    .collect(),
            );
            joints.push(chunk.iter().map(|(_, q)| *q).collect());
        }
        ActionTarget {
            poses,
            gripper_open,
            joints,
        }
    }
}
