//! Camera calibration checked against what the station knows of itself: for a recorded frame,
//! the table top and the follower at its recorded joint state (URDF geometry) are rendered
//! into the camera with the station's intrinsics and mount, and the rendered depth is compared
//! with the measured depth on the pixels they cover. A good calibration puts the rendered
//! robot and table where the camera saw them; a camera that is off by a centimetre or a degree
//! moves the robot's silhouette onto the table behind and tilts the table, and the residual
//! jumps. A wrist camera, too close to its own fingers for valid depth, is checked on the
//! table it sees from every pose of the arm. Objects on the table are not in the station:
//! they stand in front of the rendered table and count as occluded.
//!
//! The robot model is the URDF's primitives (boxes and cylinders), so on a real robot the
//! residual also holds the gap between those primitives and the real links' shapes; on the
//! simulated station, which renders the same primitives, it is zero up to rounding.

pub mod refine;

use nalgebra::Isometry3;
use thiserror::Error;

use crate::episode::{EpisodeError, EpisodeReader};
use crate::sim::SimCameraError;
use crate::sim::raster::{Rasterizer, RenderError, RenderItem, RenderSettings};
use crate::sim::station_cameras::{Part, follower_link_parts, table_part};
use crate::station::StationConfig;
use crate::station::arm::{ARM_JOINTS, JOINTS};
use crate::station::frame::{BODY_NONE, DEPTH_INVALID, RgbdFrame};

/// Measured depth this much nearer than the rendered station is something in front of it (an
/// object on the table, a held one): left out of the residual and counted as occluded.
pub const OCCLUSION_MM: f64 = 20.0;

/// Errors of a calibration check.
#[derive(Debug, Error)]
pub enum CalibrationError {
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    #[error("robot model: {0}")]
    Model(#[from] SimCameraError),
    #[error("rendering: {0}")]
    Render(#[from] RenderError),
    #[error("{0}")]
    Invalid(String),
}

/// Renders the station's known geometry, the table and the posed followers, into its cameras.
pub struct StationRenderer {
    rasterizer: Rasterizer,
    table: Part,
    /// `[arm][link][part]`.
    links: Vec<Vec<Vec<Part>>>,
}

impl StationRenderer {
    /// The table and followers of `station` (the followers from their URDF visuals).
    pub fn new(station: &StationConfig) -> Result<Self, CalibrationError> {
        Ok(Self {
            rasterizer: Rasterizer::new(RenderSettings::default())?,
            table: table_part(&station.table)?,
            links: follower_link_parts(station)?,
        })
    }

    /// What camera `camera` of `station` at `t_base_cam` sees of the table and the followers
    /// at `joints` (per arm, joint positions with the gripper motor angle last): depth in mm
    /// and a non-zero body id (1 the table, 2 … the links) where they are, 0 elsewhere.
    pub fn render(
        &mut self,
        station: &StationConfig,
        joints: &[[f64; JOINTS]],
        camera: usize,
        t_base_cam: &Isometry3<f64>,
    ) -> Result<RgbdFrame, CalibrationError> {
        let mut items = vec![RenderItem {
            mesh: &self.table.mesh,
            t_base_body: station.table.t_base_table(),
            color: self.table.color,
            body_id: 1,
        }];
        for (a, (arm, q)) in station.arms.iter().zip(joints).enumerate() {
            let q6: [f64; ARM_JOINTS] = std::array::from_fn(|i| q[i]);
            let finger = arm.gripper.follower_to_finger(q[6]);
            for (l, pose) in arm.follower.link_poses(&q6, finger).into_iter().enumerate() {
                for p in &self.links[a][l] {
                    items.push(RenderItem {
                        mesh: &p.mesh,
                        t_base_body: arm.t_base_arm * pose * p.offset,
                        color: p.color,
                        body_id: 2 + (64 * a + l) as u16,
                    });
                }
            }
        }
        let cam = &station.cameras[camera];
        Ok(self
            .rasterizer
            .render(&items, &cam.intrinsics, t_base_cam, &cam.name, 0)?)
    }
}

/// Depth residuals of one camera: measured minus rendered, on the rendered table and robot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Residuals {
    /// `|measured − rendered|` (mm) of every rendered pixel with both depths valid and not
    /// occluded.
    pub abs_mm: Vec<f64>,
    /// Rendered pixels where something nearer hid the station (see [`OCCLUSION_MM`]).
    pub occluded: usize,
    /// Rendered pixels whose measured depth was invalid.
    pub no_depth: usize,
}

impl Residuals {
    /// Adds the rendered pixels of `rendered` against `measured` (same camera and size).
    pub fn add(&mut self, rendered: &RgbdFrame, measured: &[u16]) {
        for ((&id, &r), &m) in rendered
            .body_id
            .iter()
            .zip(&rendered.depth_mm)
            .zip(measured)
        {
            if id == BODY_NONE || r == DEPTH_INVALID {
                continue;
            }
            if m == DEPTH_INVALID {
                self.no_depth += 1;
                continue;
            }
            let d = f64::from(m) - f64::from(r);
            if d < -OCCLUSION_MM {
                self.occluded += 1;
            } else {
                self.abs_mm.push(d.abs());
            }
        }
    }

    /// The `q`-quantile (0 … 1) of the absolute residuals, mm; `None` without any.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.abs_mm.is_empty() {
            return None;
        }
        let mut v = self.abs_mm.clone();
        let k = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
        let (_, x, _) = v.select_nth_unstable_by(k, f64::total_cmp);
        Some(*x)
    }
}

/// The check of one camera over an episode.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCheck {
    /// Camera name.
    pub camera: String,
    /// Frames compared.
    pub frames: usize,
    /// What the rendered pixels gave.
    pub residuals: Residuals,
}

impl CameraCheck {
    /// Median absolute residual, mm.
    pub fn median_mm(&self) -> Option<f64> {
        self.residuals.quantile(0.5)
    }

    /// 90th percentile of the absolute residual, mm.
    pub fn p90_mm(&self) -> Option<f64> {
        self.residuals.quantile(0.9)
    }
}

/// One recorded frame of a camera with the followers' joints at its capture time.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedFrame {
    /// Index of the camera in the station.
    pub camera: usize,
    /// Its measured depth, mm.
    pub depth_mm: Vec<u16>,
    /// Its colour image, RGB8 (decoded from the recorded JPEG).
    pub color: Vec<u8>,
    /// Per arm, the follower's joint positions at the control tick nearest the capture.
    pub joints: Vec<[f64; JOINTS]>,
    /// Capture time, ns.
    pub stamp_ns: u64,
}

/// Every `frame_stride`-th frame of each camera of `station` in the episode `reader` reads,
/// with the followers' joints at the control tick nearest its capture time. `station` must
/// have the episode's arms and cameras of the recorded sizes.
pub fn recorded_frames(
    reader: &EpisodeReader,
    station: &StationConfig,
    frame_stride: usize,
) -> Result<Vec<RecordedFrame>, CalibrationError> {
    let meta = reader.meta();
    let arm_names: Vec<&str> = meta.arms.iter().map(String::as_str).collect();
    let station_arms: Vec<&str> = station.arms.iter().map(|a| a.name.as_str()).collect();
    if arm_names != station_arms {
        return Err(CalibrationError::Invalid(format!(
            "{}: the episode's arms {arm_names:?} are not the station's {station_arms:?}",
            reader.path().display()
        )));
    }
    let stride = frame_stride.max(1);
    let mut out = Vec::new();
    // Per camera: the last frame stamp seen, and how many distinct frames so far.
    let mut seen: Vec<(Option<u64>, usize)> = vec![(None, 0); station.cameras.len()];
    let mut previous: Option<(u64, Vec<[f64; JOINTS]>)> = None;
    for step in reader.steps() {
        let step = step?;
        if step.arms.len() != station.arms.len() {
            continue;
        }
        let joints: Vec<[f64; JOINTS]> = step.arms.iter().map(|a| a.follower.position).collect();
        for f in &step.frames {
            let Some(c) = station
                .cameras
                .iter()
                .position(|k| k.name == f.frame.camera)
            else {
                continue;
            };
            let stamp = f.frame.stamp_ns;
            if seen[c].0 == Some(stamp) || stamp > step.stamp_ns {
                continue;
            }
            seen[c].0 = Some(stamp);
            seen[c].1 += 1;
            if !(seen[c].1 - 1).is_multiple_of(stride) {
                continue;
            }
            let cam = &station.cameras[c];
            if (f.frame.width, f.frame.height) != (cam.intrinsics.width, cam.intrinsics.height) {
                return Err(CalibrationError::Invalid(format!(
                    "{}: camera `{}` frames are {}×{}, the station says {}×{}",
                    reader.path().display(),
                    cam.name,
                    f.frame.width,
                    f.frame.height,
                    cam.intrinsics.width,
                    cam.intrinsics.height
                )));
            }
            // The tick nearest the capture: this one or the one before.
            let q = match &previous {
                Some((t, q)) if stamp.abs_diff(*t) < stamp.abs_diff(step.stamp_ns) => q,
                _ => &joints,
            };
            out.push(RecordedFrame {
                camera: c,
                depth_mm: f.frame.depth_mm.clone(),
                color: f.frame.color.clone(),
                joints: q.clone(),
                stamp_ns: stamp,
            });
        }
        previous = Some((step.stamp_ns, joints));
    }
    Ok(out)
}

/// `T_base_cam` of camera `camera` of `station` with the followers at `joints` (a wrist camera
/// rides on its arm's FK).
pub fn t_base_cam(
    station: &StationConfig,
    camera: usize,
    joints: &[[f64; JOINTS]],
) -> Result<Isometry3<f64>, CalibrationError> {
    let cam = &station.cameras[camera];
    cam.mount
        .t_base_cam(|arm| {
            let a = station.arms.get(arm)?;
            let q = joints.get(arm)?;
            let q6: [f64; ARM_JOINTS] = std::array::from_fn(|i| q[i]);
            Some(a.t_base_arm * a.follower.ee_pose(&q6))
        })
        .ok_or_else(|| {
            CalibrationError::Invalid(format!("camera `{}`: no arm to ride on", cam.name))
        })
}

/// Checks every camera of `station` on the episode `reader` reads: every `frame_stride`-th
/// frame of each camera, with the followers at the recorded joint state of the control tick
/// nearest the frame's capture time. `station` is the calibration under test: the episode's
/// own ([`EpisodeReader::station`]) or an edited copy with the same cameras and arms.
pub fn check_episode(
    reader: &EpisodeReader,
    station: &StationConfig,
    frame_stride: usize,
) -> Result<Vec<CameraCheck>, CalibrationError> {
    check_frames(station, &recorded_frames(reader, station, frame_stride)?)
}

/// [`check_episode`] on frames already read ([`recorded_frames`]).
pub fn check_frames(
    station: &StationConfig,
    frames: &[RecordedFrame],
) -> Result<Vec<CameraCheck>, CalibrationError> {
    check_frames_each(station, frames, |_, _| {})
}

/// [`check_frames`], handing `each` every frame with its rendering (for an overlay or a
/// per-frame residual) as it goes.
pub fn check_frames_each(
    station: &StationConfig,
    frames: &[RecordedFrame],
    mut each: impl FnMut(&RecordedFrame, &RgbdFrame),
) -> Result<Vec<CameraCheck>, CalibrationError> {
    let mut renderer = StationRenderer::new(station)?;
    let mut checks: Vec<CameraCheck> = station
        .cameras
        .iter()
        .map(|c| CameraCheck {
            camera: c.name.clone(),
            frames: 0,
            residuals: Residuals::default(),
        })
        .collect();
    for f in frames {
        let t = t_base_cam(station, f.camera, &f.joints)?;
        let rendered = renderer.render(station, &f.joints, f.camera, &t)?;
        checks[f.camera].residuals.add(&rendered, &f.depth_mm);
        checks[f.camera].frames += 1;
        each(f, &rendered);
    }
    Ok(checks)
}

/// Residual this large (mm) marks a pixel red in an [`overlay`].
pub const OVERLAY_OFF_MM: f64 = 10.0;

/// The colour image `color` (RGB8) with what calibration says about it drawn on: the outline
/// of the rendered robot in green and of the rendered table in blue, and every rendered pixel
/// whose measured depth is more than [`OVERLAY_OFF_MM`] off tinted red (occluded pixels, where
/// something stands in front, are left alone). A calibrated camera shows the outline on the
/// robot's edges and little red.
pub fn overlay(color: &[u8], rendered: &RgbdFrame, measured: &[u16]) -> Vec<u8> {
    let (w, h) = (rendered.width as usize, rendered.height as usize);
    let mut out = color.to_vec();
    out.resize(3 * w * h, 0);
    let id = |x: usize, y: usize| rendered.body_id[y * w + x];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let (r, m) = (rendered.depth_mm[i], measured[i]);
            let px = &mut out[3 * i..3 * i + 3];
            if r != DEPTH_INVALID && m != DEPTH_INVALID {
                let d = f64::from(m) - f64::from(r);
                if d.abs() > OVERLAY_OFF_MM && d > -OCCLUSION_MM {
                    px.copy_from_slice(&[(u16::from(px[0]) / 2 + 127) as u8, px[1] / 2, px[2] / 2]);
                }
            }
            let here = id(x, y);
            let edge = [
                (x.wrapping_sub(1), y),
                (x + 1, y),
                (x, y.wrapping_sub(1)),
                (x, y + 1),
            ]
            .iter()
            .any(|&(u, v)| u < w && v < h && id(u, v) != here);
            if edge {
                // The edge pixel on the body's side, coloured by the body.
                match here {
                    BODY_NONE => {}
                    1 => px.copy_from_slice(&[60, 140, 255]),
                    _ => px.copy_from_slice(&[40, 255, 90]),
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 6×4 rendering with body 2 (a link) on columns 2…3 at 500 mm, the table (1) elsewhere
    /// at 900 mm.
    fn rendered() -> RgbdFrame {
        let (w, h) = (6usize, 4usize);
        let body: Vec<u16> = (0..w * h)
            .map(|i| if (2..4).contains(&(i % w)) { 2 } else { 1 })
            .collect();
        RgbdFrame {
            camera: "front".into(),
            stamp_ns: 0,
            width: w as u32,
            height: h as u32,
            color: Vec::new(),
            depth_mm: body
                .iter()
                .map(|&b| if b == 2 { 500 } else { 900 })
                .collect(),
            body_id: body,
        }
    }

    #[test]
    fn the_overlay_outlines_bodies_and_marks_depth_that_is_off() {
        let r = rendered();
        let grey = vec![100u8; 3 * 24];
        let px = |img: &[u8], x: usize, y: usize| -> [u8; 3] {
            let i = 3 * (y * 6 + x);
            [img[i], img[i + 1], img[i + 2]]
        };
        // Measured as rendered: no red; the link's edge columns green, the table's blue.
        let same = overlay(&grey, &r, &r.depth_mm);
        assert_eq!(px(&same, 0, 0), [100, 100, 100]);
        assert_eq!(px(&same, 2, 1), [40, 255, 90]);
        assert_eq!(px(&same, 1, 1), [60, 140, 255]);
        // The table 15 mm farther than rendered: tinted red away from the edges; 30 mm nearer
        // (an object in front): left alone.
        let mut far = r.depth_mm.clone();
        far[0] = 915;
        far[6] = 870;
        let off = overlay(&grey, &r, &far);
        assert_eq!(px(&off, 0, 0), [177, 50, 50]);
        assert_eq!(px(&off, 0, 1), [100, 100, 100]);
    }

    #[test]
    fn residual_quantiles_leave_out_occlusions_and_missing_depth() {
        let r = rendered();
        let mut measured = r.depth_mm.clone();
        measured[0] = 903; // 3 mm off
        measured[1] = 850; // 50 mm nearer: occluded
        measured[2] = DEPTH_INVALID;
        let mut res = Residuals::default();
        res.add(&r, &measured);
        assert_eq!((res.abs_mm.len(), res.occluded, res.no_depth), (22, 1, 1));
        assert_eq!(res.quantile(0.5), Some(0.0));
        assert_eq!(res.quantile(1.0), Some(3.0));
    }
}
