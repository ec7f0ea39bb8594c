//! A checkpoint as the Debug screen's policy: each frame's cameras (those the preset names)
//! and the first arm's proprioception go through `GeomVla::step`, and what it predicted comes
//! back in the frame, in the world frame.

use super::source::Annotator;
use geomvla_model::checkpoint;
use geomvla_model::observation::{ArmProprio, CameraView, Observation};
use geomvla_model::policy::{GeomVla, Prediction};
use geomvla_recorder::station::GripperCalibration;
use geomvla_viewer::debug_frame::{DebugFrame, EePathStep, PolicyFrame, StageTimings};
use std::path::Path;

/// A loaded checkpoint on the CPU.
pub struct CheckpointPolicy {
    model: GeomVla,
    name: String,
    trained: bool,
    /// Gripper calibration of each arm, to turn motor angles into openness.
    grippers: Vec<GripperCalibration>,
}

impl CheckpointPolicy {
    /// Loads the checkpoint directory `dir`; errors name the file and what does not fit.
    pub fn load(dir: &Path, grippers: Vec<GripperCalibration>) -> Result<Self, String> {
        let c = checkpoint::load(dir, &candle_core::Device::Cpu).map_err(|e| e.to_string())?;
        Ok(Self {
            name: format!(
                "`{}`{}",
                c.config.preset,
                if c.trained { "" } else { " (untrained)" }
            ),
            trained: c.trained,
            model: c.model,
            grippers,
        })
    }

    /// The observation the policy sees in `frame`.
    pub fn observation(&self, frame: &DebugFrame) -> Result<Observation, String> {
        let views = self
            .model
            .config()
            .views
            .iter()
            .map(|name| {
                let c = frame
                    .cameras
                    .iter()
                    .find(|c| &c.name == name)
                    .ok_or_else(|| {
                        let have: Vec<&str> =
                            frame.cameras.iter().map(|c| c.name.as_str()).collect();
                        format!("the checkpoint needs camera `{name}`; this frame has {have:?}")
                    })?;
                let k = &c.intrinsics;
                Ok(CameraView {
                    name: c.name.clone(),
                    width: k.width,
                    height: k.height,
                    rgb: c.rgb.clone(),
                    depth_m: c.depth_mm.iter().map(|&d| d as f32 / 1000.0).collect(),
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                    t_base_cam: c.t_world_cam,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        let proprio = frame
            .arms
            .iter()
            .zip(&self.grippers)
            .take(self.model.config().action.arms)
            .map(|(arm, g)| ArmProprio {
                ee_pose_base: arm.ee_pose,
                gripper_open: g.follower_normalize(arm.joints[6]).clamp(0.0, 1.0),
            })
            .collect();
        Ok(Observation {
            views,
            proprio,
            instruction: frame.instruction.clone(),
        })
    }

    /// The prediction in the debugger's terms (trajectories start at their anchor).
    pub fn policy_frame(&self, p: &Prediction) -> PolicyFrame {
        let f32s = |v: &[f64; 3]| v.map(|c| c as f32);
        let t = &p.timings;
        PolicyFrame {
            anchors: p.anchors.iter().map(f32s).collect(),
            anchor_valid: p.anchor_valid.clone(),
            trajectories: p
                .anchors
                .iter()
                .zip(&p.trajectories)
                .map(|(a, traj)| std::iter::once(a).chain(traj).map(f32s).collect())
                .collect(),
            tokens: p
                .scene_tokens
                .iter()
                .map(|t| f32s(&t.position_base))
                .collect(),
            token_norms: p
                .scene_tokens
                .iter()
                .map(|t| t.feature_norm as f32)
                .collect(),
            // Poses come back in the frame the observation was in: the station's world frame.
            actions: p
                .actions
                .iter()
                .map(|chunk| {
                    chunk
                        .iter()
                        .map(|a| EePathStep {
                            pose: a.ee_pose_base,
                            gripper_open: a.gripper_open,
                        })
                        .collect()
                })
                .collect(),
            trained: self.trained,
            timings: StageTimings {
                vlm_ms: t.vlm_ms,
                trajectory_ms: t.trajectory_ms,
                action_ms: t.action_ms,
                display_ms: t.display_ms,
                total_ms: t.total_ms,
            },
        }
    }
}

impl Annotator for CheckpointPolicy {
    fn describe(&self) -> String {
        self.name.clone()
    }

    fn annotate(&mut self, frame: &mut DebugFrame, seed: u64) -> Result<(), String> {
        let obs = self.observation(frame)?;
        let p = self.model.step(&obs, seed).map_err(|e| e.to_string())?;
        frame.prediction = Some(self.policy_frame(&p));
        Ok(())
    }
}
