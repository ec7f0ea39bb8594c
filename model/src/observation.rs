//! The policy's input: multi-view RGB-D images, per-arm proprioception and the instruction.
//!
//! Independent of the recorder crate; frames follow the house convention (`t_base_cam` maps
//! points from the camera's optical frame — x right, y down, z forward — into the robot base).

use nalgebra::Isometry3;

use crate::error::{ModelError, ModelResult};

/// One calibrated RGB-D camera image.
#[derive(Clone, Debug)]
pub struct CameraView {
    /// Camera name (e.g. `cam_high`).
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Row-major RGB8 pixels, `3·width·height` bytes.
    pub rgb: Vec<u8>,
    /// Row-major depth in metres, `width·height` values; 0 or non-finite marks invalid depth.
    pub depth_m: Vec<f32>,
    /// Focal length along x in pixels.
    pub fx: f64,
    /// Focal length along y in pixels.
    pub fy: f64,
    /// Principal point x in pixels (pixel centres at integer coordinates).
    pub cx: f64,
    /// Principal point y in pixels.
    pub cy: f64,
    /// Camera pose: maps points in the camera optical frame into the robot base frame.
    pub t_base_cam: Isometry3<f64>,
}

/// Proprioception of one arm.
#[derive(Clone, Debug)]
pub struct ArmProprio {
    /// End-effector pose in the robot base frame.
    pub ee_pose_base: Isometry3<f64>,
    /// Gripper opening, 0 closed … 1 open.
    pub gripper_open: f64,
}

/// Everything the policy sees at one control step.
#[derive(Clone, Debug)]
pub struct Observation {
    /// Camera views, the front camera first (its anchors drive the trajectory denoiser).
    pub views: Vec<CameraView>,
    /// One entry per controlled arm.
    pub proprio: Vec<ArmProprio>,
    /// The language instruction.
    pub instruction: String,
    /// Privileged state, known exactly only in simulation: the task objects' poses in the
    /// robot base frame, in the task's order (object 0 is the first the task names). Read
    /// only by a model built for the privileged-state diagnostic
    /// ([`crate::config::GeomVlaConfig::privileged_objects`]); empty everywhere else.
    pub objects: Vec<Isometry3<f64>>,
}

impl CameraView {
    /// Depth at integer pixel `(x, y)` if it is valid (finite and positive).
    pub fn depth_at(&self, x: u32, y: u32) -> Option<f32> {
        let d = *self
            .depth_m
            .get(y as usize * self.width as usize + x as usize)?;
        (d.is_finite() && d > 0.0).then_some(d)
    }

    /// Checks buffer sizes and calibration; the error names the view and the bad value.
    pub fn validate(&self) -> ModelResult<()> {
        let bad = |what: String| {
            Err(ModelError::InvalidObservation(format!(
                "camera view `{}`: {what}",
                self.name
            )))
        };
        if self.width == 0 || self.height == 0 {
            return bad(format!(
                "image size {}x{} has a zero side",
                self.width, self.height
            ));
        }
        let pixels = self.width as usize * self.height as usize;
        if self.rgb.len() != 3 * pixels {
            return bad(format!(
                "rgb buffer has {} bytes, expected 3·{}·{} = {}",
                self.rgb.len(),
                self.width,
                self.height,
                3 * pixels
            ));
        }
        if self.depth_m.len() != pixels {
            return bad(format!(
                "depth buffer has {} values, expected {}·{} = {}",
                self.depth_m.len(),
                self.width,
                self.height,
                pixels
            ));
        }
        for (name, v) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            if !v.is_finite() {
                return bad(format!("intrinsic {name} = {v} is not finite"));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return bad(format!(
                "focal lengths fx = {}, fy = {} must be positive",
                self.fx, self.fy
            ));
        }
        let t = &self.t_base_cam;
        let finite = t.translation.vector.iter().all(|v| v.is_finite())
            && t.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return bad("extrinsic t_base_cam has non-finite entries".into());
        }
        if (t.rotation.coords.norm() - 1.0).abs() > 1e-6 {
            return bad(format!(
                "extrinsic rotation quaternion has norm {} (expected 1)",
                t.rotation.coords.norm()
            ));
        }
        Ok(())
    }
}

/// Whether every entry of `pose` (translation and rotation quaternion) is finite.
fn pose_is_finite(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
}

impl ArmProprio {
    /// Checks that the pose and gripper value are finite and the gripper is in `[0, 1]`.
    pub fn validate(&self, arm: usize) -> ModelResult<()> {
        if !pose_is_finite(&self.ee_pose_base) {
            return Err(ModelError::InvalidObservation(format!(
                "arm {arm}: end-effector pose has non-finite entries"
            )));
        }
        if !(0.0..=1.0).contains(&self.gripper_open) {
            return Err(ModelError::InvalidObservation(format!(
                "arm {arm}: gripper_open = {} is outside [0, 1]",
                self.gripper_open
            )));
        }
        Ok(())
    }
}

impl Observation {
    /// Validates every view and arm; at least one view and one arm are required.
    pub fn validate(&self) -> ModelResult<()> {
        if self.views.is_empty() {
            return Err(ModelError::InvalidObservation(
                "no camera views (the front view is required)".into(),
            ));
        }
        if self.proprio.is_empty() {
            return Err(ModelError::InvalidObservation(
                "no arm proprioception".into(),
            ));
        }
        for v in &self.views {
            v.validate()?;
        }
        for (i, a) in self.proprio.iter().enumerate() {
            a.validate(i)?;
        }
        for (i, p) in self.objects.iter().enumerate() {
            if !pose_is_finite(p) {
                return Err(ModelError::InvalidObservation(format!(
                    "task object {i}: pose has non-finite entries"
                )));
            }
        }
        Ok(())
    }

    /// The front camera view (the first one).
    pub fn front(&self) -> ModelResult<&CameraView> {
        self.views.first().ok_or_else(|| {
            ModelError::InvalidObservation("no camera views (the front view is required)".into())
        })
    }
}
