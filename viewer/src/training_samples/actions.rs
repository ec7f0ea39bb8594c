//! Proprioception from the measured follower joints and the demonstrated action chunk from
//! the follower's or the leader's joints ([`ActionSource`]): the end-effector pose by forward
//! kinematics in the station base frame, the gripper openness, and the joint angles themselves
//! (the joint-angle denoiser's targets).

use geomvla_model::observation::ArmProprio;
use geomvla_model::policy::ActionTarget;
use geomvla_recorder::episode::ArmStep;
use geomvla_recorder::station::ArmConfig;
use geomvla_recorder::station::leader_to_follower;

use super::ActionSource;
use crate::episode_source::EpisodeSource;
use crate::runtime::policy_input::arm_proprio;

/// One arm at one step: its proprioception and measured joint angles (waist … gripper).
type ArmState = (ArmProprio, [f64; 7]);

/// Per arm and step, the follower's proprioception and the action source's states; a step
/// where an arm's joint state is missing holds the last one before it.
pub(super) struct ArmSeries {
    /// `[arm][step]` of the follower; `None` before the arm's first joint state.
    states: Vec<Vec<Option<ArmState>>>,
    /// `[arm][step]` the chunk reads: the follower's (`states` again) or the leader's.
    commands: Vec<Vec<Option<ArmState>>>,
    /// Chunk step `k` (1-based) reads step `i + k - lead`.
    lead: usize,
}

/// One arm's states over the episode, read by `joints` (`None` where the step has none),
/// each holding the last one before it.
fn series(
    source: &EpisodeSource,
    name: &str,
    cfg: &ArmConfig,
    joints: impl Fn(&ArmStep) -> Option<[f64; 7]>,
) -> Vec<Option<ArmState>> {
    let mut last: Option<ArmState> = None;
    (0..source.len())
        .map(|i| {
            if let Some(q) = source
                .step(i)
                .arms
                .iter()
                .find(|a| a.arm == name)
                .and_then(&joints)
            {
                last = Some((arm_proprio(cfg, &q), q));
            }
            last.clone()
        })
        .collect()
}

impl ArmSeries {
    /// The first `arms` episode arms of `source`, step by step, the chunk read from `actions`.
    /// An arm missing from the station, or an episode without leader states for
    /// [`ActionSource::Leader`], is an error message naming it.
    pub fn new(source: &EpisodeSource, arms: usize, actions: ActionSource) -> Result<Self, String> {
        let meta = source.meta();
        let station = source.station();
        if meta.arms.len() < arms {
            return Err(format!(
                "the model controls {arms} arm(s); the episode has {} ([{}])",
                meta.arms.len(),
                meta.arms.join(", ")
            ));
        }
        let mut states = Vec::with_capacity(arms);
        let mut commands = Vec::with_capacity(arms);
        for name in &meta.arms[..arms] {
            let cfg = station
                .arms
                .iter()
                .find(|c| &c.name == name)
                .ok_or_else(|| format!("arm `{name}` is not in the station config"))?;
            let follower = series(source, name, cfg, |a| Some(a.follower.position));
            commands.push(match actions {
                ActionSource::Follower => follower.clone(),
                ActionSource::Leader => {
                    let leader = series(source, name, cfg, |a| {
                        a.leader
                            .as_ref()
                            .map(|l| leader_to_follower(&l.position, &cfg.gripper))
                    });
                    if leader.iter().all(Option::is_none) {
                        return Err(format!(
                            "the action chunk is to come from the leader, but arm `{name}` has \
                             no leader joint states"
                        ));
                    }
                    leader
                }
            });
            states.push(follower);
        }
        let lead = match actions {
            ActionSource::Follower => 0,
            ActionSource::Leader => 1,
        };
        Ok(Self {
            states,
            commands,
            lead,
        })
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

    /// The chunk after step `i`: per arm, the poses of steps `i+1 ..= i+horizon` of the
    /// follower (or `i ..= i+horizon−1` of the leader, whose command at `i` is the follower's
    /// next move), the gripper binarised (1 open when its openness is at least ½, else 0) and
    /// the joint angles. Past the episode's last step the arm holds its last state; a leader
    /// step before the first leader state takes the first one. Call after [`Self::proprio`]
    /// succeeded for `i`.
    pub fn target(&self, i: usize, horizon: usize) -> ActionTarget {
        let mut poses = Vec::with_capacity(self.commands.len());
        let mut gripper_open = Vec::with_capacity(self.commands.len());
        let mut joints = Vec::with_capacity(self.commands.len());
        for s in &self.commands {
            let last = s.len().saturating_sub(1);
            let first = s.iter().find_map(Option::as_ref);
            let chunk: Vec<&ArmState> = (1..=horizon)
                .filter_map(|k| s.get((i + k - self.lead).min(last))?.as_ref().or(first))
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
