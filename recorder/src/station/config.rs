//! The station description (TOML): arms, table and cameras of one rig, simulated or real.

use super::gripper::GripperCalibration;
use crate::station::kinematics::{ArmModel, RobotError};
use crate::station::pinhole::CameraIntrinsics;
use crate::station::pose::PoseSpec;
use nalgebra::Isometry3;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors while loading a station description.
#[derive(Debug, Error)]
pub enum StationError {
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
    #[error("{file}: cannot read")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Robot(#[from] RobotError),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmSpec {
    name: String,
    follower_urdf: String,
    leader_urdf: String,
    t_base_arm: PoseSpec,
    gripper: GripperCalibration,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSpec {
    name: String,
    attached_to: Option<String>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    depth_min: f64,
    depth_max: f64,
    pose: PoseSpec,
    depth_sensor: Option<DepthSensorSpec>,
}

/// `[cameras.depth_sensor]`: a depth stream of its own (a UVC depth node), to register to the
/// colour camera.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DepthSensorSpec {
    /// Metres per depth count (0.001 on the RealSense D435, 0.0001 on the D405).
    unit_m: f64,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    /// `T_color_depth`: the depth sensor's optical frame in the colour camera's.
    pose: PoseSpec,
}

/// The table top: an axis-aligned slab whose top surface is z = 0 of the base frame.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableConfig {
    /// xy of the top's centre in the base frame.
    pub center: [f64; 2],
    /// Extent along x and y (m).
    pub size: [f64; 2],
    pub thickness: f64,
    pub color: [u8; 3],
}

impl TableConfig {
    /// Pose of the table slab's centre in the base frame (its top surface is z = 0).
    pub fn t_base_table(&self) -> Isometry3<f64> {
        Isometry3::translation(self.center[0], self.center[1], -self.thickness / 2.0)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StationSpec {
    name: String,
    control_hz: f64,
    camera_hz: f64,
    table: TableConfig,
    arms: Vec<ArmSpec>,
    cameras: Vec<CameraSpec>,
}

/// One arm of the station: leader and follower models, where it stands, its gripper calibration.
#[derive(Clone, Debug)]
pub struct ArmConfig {
    pub name: String,
    /// T_base_arm: the arm's own base in the station base frame.
    pub t_base_arm: Isometry3<f64>,
    pub follower: ArmModel,
    pub leader: ArmModel,
    pub gripper: GripperCalibration,
    /// The follower and leader URDFs as read: `(file name, text)`, for episode attachments.
    pub urdf_files: Vec<(String, String)>,
}

/// Where a camera is mounted.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraMount {
    /// Fixed in the station: the pose is T_base_cam.
    Base(Isometry3<f64>),
    /// On an arm's tool link: the pose is T_ee_cam; `arm` indexes [`StationConfig::arms`].
    Wrist {
        arm: usize,
        t_ee_cam: Isometry3<f64>,
    },
}

impl CameraMount {
    /// `T_base_cam`, given a way to get `T_base_ee` of the arm a wrist camera rides on;
    /// `None` when that pose is unknown.
    pub fn t_base_cam(
        &self,
        t_base_ee: impl FnOnce(usize) -> Option<Isometry3<f64>>,
    ) -> Option<Isometry3<f64>> {
        match self {
            Self::Base(t) => Some(*t),
            Self::Wrist { arm, t_ee_cam } => t_base_ee(*arm).map(|ee| ee * t_ee_cam),
        }
    }
}

/// One RGB-D camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraConfig {
    pub name: String,
    pub intrinsics: CameraIntrinsics,
    pub mount: CameraMount,
    /// The depth sensor, when its stream is separate from the colour one and needs
    /// registering (`None`: the camera delivers depth registered to colour, or none).
    pub depth_sensor: Option<DepthSensor>,
}

/// A camera's separate depth sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthSensor {
    /// Metres per depth count of its stream.
    pub unit_m: f64,
    /// Its own intrinsics (the valid depth range is the camera's).
    pub intrinsics: CameraIntrinsics,
    /// `T_color_depth`: its optical frame in the colour camera's.
    pub t_color_depth: Isometry3<f64>,
}

/// A whole station: the first arm's base frame is the station's `base` frame.
#[derive(Clone, Debug)]
pub struct StationConfig {
    pub name: String,
    pub control_hz: f64,
    pub camera_hz: f64,
    pub table: TableConfig,
    pub arms: Vec<ArmConfig>,
    pub cameras: Vec<CameraConfig>,
    /// Where it was read from (for messages and MCAP attachments).
    pub origin: String,
    /// The TOML text as read.
    pub source_text: String,
}

/// Reads a URDF path of a station file: its text and a name for errors, or why not.
pub type AssetResolver<'a> = dyn Fn(&str) -> Result<(String, String), String> + 'a;

impl StationConfig {
    /// The simulated ALOHA2 station shipped with geomvla.
    pub fn builtin_sim() -> Result<Self, StationError> {
        Self::from_toml_str(
            geomvla_assets::ALOHA2_SIM_STATION,
            "assets/station/aloha2_sim.toml",
            None,
        )
    }

    /// Reads a station file; URDF paths resolve relative to it, then to the embedded assets.
    pub fn load(path: &Path) -> Result<Self, StationError> {
        let text = std::fs::read_to_string(path).map_err(|source| StationError::Io {
            file: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string(), path.parent())
    }

    /// Parses station TOML; `origin` names it in errors, `dir` resolves relative URDF paths.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        dir: Option<&Path>,
    ) -> Result<Self, StationError> {
        Self::from_toml_str_with(text, origin, &|rel| read_asset(rel, dir))
    }

    /// Parses station TOML, reading each URDF path through `resolve`, which returns the
    /// file's text and a name for errors (an episode resolves them from its attachments).
    pub fn from_toml_str_with(
        text: &str,
        origin: &str,
        resolve: &AssetResolver<'_>,
    ) -> Result<Self, StationError> {
        let invalid = |message: String| StationError::Invalid {
            file: origin.to_string(),
            message,
        };
        let spec: StationSpec = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if !(spec.control_hz > 0.0 && spec.camera_hz > 0.0) {
            return Err(invalid("control_hz and camera_hz must be positive".into()));
        }
        if spec.arms.is_empty() {
            return Err(invalid("at least one [[arms]] entry is needed".into()));
        }
        let mut arms = Vec::new();
        for a in &spec.arms {
            let ctx = |m: String| invalid(format!("arm `{}`: {m}", a.name));
            let (follower_text, follower_origin) = resolve(&a.follower_urdf).map_err(ctx)?;
            let (leader_text, leader_origin) = resolve(&a.leader_urdf).map_err(ctx)?;
            let g = &a.gripper;
            if (g.leader_open - g.leader_close).abs() < 1e-6
                || (g.follower_open - g.follower_close).abs() < 1e-6
            {
                return Err(ctx("gripper open and close values must differ".into()));
            }
            arms.push(ArmConfig {
                name: a.name.clone(),
                t_base_arm: a
                    .t_base_arm
                    .to_isometry()
                    .map_err(|m| ctx(format!("t_base_arm: {m}")))?,
                follower: ArmModel::from_urdf_str(&follower_text, &follower_origin)?,
                leader: ArmModel::from_urdf_str(&leader_text, &leader_origin)?,
                gripper: a.gripper,
                urdf_files: [
                    (&follower_origin, follower_text),
                    (&leader_origin, leader_text),
                ]
                .into_iter()
                .map(|(origin, text)| {
                    let name = Path::new(origin)
                        .file_name()
                        .map_or(origin.clone(), |n| n.to_string_lossy().into_owned());
                    (name, text)
                })
                .collect(),
            });
        }
        let mut cameras = Vec::new();
        for c in &spec.cameras {
            let ctx = |m: String| invalid(format!("camera `{}`: {m}", c.name));
            let intrinsics = CameraIntrinsics {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                width: c.width,
                height: c.height,
                depth_min: c.depth_min,
                depth_max: c.depth_max,
            };
            if !(c.fx > 0.0 && c.fy > 0.0 && c.width > 0 && c.height > 0) {
                return Err(ctx("fx, fy, width and height must be positive".into()));
            }
            if !(c.depth_min > 0.0 && c.depth_max > c.depth_min) {
                return Err(ctx("need 0 < depth_min < depth_max".into()));
            }
            if cameras.iter().any(|k: &CameraConfig| k.name == c.name) {
                return Err(ctx("duplicate camera name".into()));
            }
            let pose = c
                .pose
                .to_isometry()
                .map_err(|m| ctx(format!("pose: {m}")))?;
            let mount = match &c.attached_to {
                None => CameraMount::Base(pose),
                Some(arm) => CameraMount::Wrist {
                    arm: arms
                        .iter()
                        .position(|a| &a.name == arm)
                        .ok_or_else(|| ctx(format!("attached_to names unknown arm `{arm}`")))?,
                    t_ee_cam: pose,
                },
            };
            let depth_sensor = match &c.depth_sensor {
                None => None,
                Some(d) => {
                    let ctx = |m: String| ctx(format!("depth_sensor: {m}"));
                    if !(d.unit_m.is_finite() && d.unit_m > 0.0) {
                        return Err(ctx(format!(
                            "unit_m must be a positive number of metres per count, got {}",
                            d.unit_m
                        )));
                    }
                    if !(d.fx > 0.0 && d.fy > 0.0 && d.width > 0 && d.height > 0) {
                        return Err(ctx("fx, fy, width and height must be positive".into()));
                    }
                    Some(DepthSensor {
                        unit_m: d.unit_m,
                        intrinsics: CameraIntrinsics {
                            fx: d.fx,
                            fy: d.fy,
                            cx: d.cx,
                            cy: d.cy,
                            width: d.width,
                            height: d.height,
                            ..intrinsics
                        },
                        t_color_depth: d
                            .pose
                            .to_isometry()
                            .map_err(|m| ctx(format!("pose: {m}")))?,
                    })
                }
            };
            cameras.push(CameraConfig {
                name: c.name.clone(),
                intrinsics,
                mount,
                depth_sensor,
            });
        }
        Ok(Self {
            name: spec.name,
            control_hz: spec.control_hz,
            camera_hz: spec.camera_hz,
            table: spec.table,
            arms,
            cameras,
            origin: origin.to_string(),
            source_text: text.to_string(),
        })
    }

    /// A camera by name.
    pub fn camera(&self, name: &str) -> Option<&CameraConfig> {
        self.cameras.iter().find(|c| c.name == name)
    }
}

/// Reads `rel` next to the station file, else from the embedded assets (path normalised
/// relative to `assets/station/`). Returns the text and where it came from.
pub fn read_asset(rel: &str, dir: Option<&Path>) -> Result<(String, String), String> {
    if let Some(dir) = dir {
        let path = dir.join(rel);
        if path.exists() {
            let text = std::fs::read_to_string(&path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            return Ok((text, path.display().to_string()));
        }
    }
    let mut parts: Vec<&str> = vec!["station"];
    for comp in Path::new(rel).components() {
        match comp {
            std::path::Component::ParentDir => {
                parts.pop();
            }
            std::path::Component::Normal(s) => parts.push(s.to_str().unwrap_or("")),
            _ => {}
        }
    }
    let name = parts.join("/");
    geomvla_assets::embedded(&name)
        .map(|t| (t.to_string(), format!("assets/{name}")))
        .ok_or_else(|| {
            let tried: PathBuf = dir.map(|d| d.join(rel)).unwrap_or_else(|| rel.into());
            format!(
                "URDF `{rel}` not found (tried {} and the embedded assets/{name})",
                tried.display()
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_station_loads_with_three_cameras() {
        let s = StationConfig::builtin_sim().unwrap();
        assert_eq!(s.arms.len(), 1);
        let names: Vec<_> = s.cameras.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["front", "back", "wrist"]);
        assert!(matches!(
            s.camera("wrist").unwrap().mount,
            CameraMount::Wrist { arm: 0, .. }
        ));
    }

    #[test]
    fn the_real_station_gives_each_camera_its_depth_sensor() {
        let s = StationConfig::from_toml_str(
            geomvla_assets::ALOHA2_REAL_STATION,
            "assets/station/aloha2_real.toml",
            None,
        )
        .unwrap();
        let names: Vec<_> = s.cameras.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["front", "back", "wrist"]);
        let front = s.camera("front").unwrap().depth_sensor.unwrap();
        assert_eq!(front.unit_m, 0.001);
        assert_eq!(front.intrinsics.fx, 385.0);
        assert_eq!(front.intrinsics.depth_min, 0.28, "the camera's range");
        assert!((front.t_color_depth.translation.x + 0.015).abs() < 1e-12);
        let wrist = s.camera("wrist").unwrap().depth_sensor.unwrap();
        assert_eq!(wrist.unit_m, 0.0001);
        assert_eq!(wrist.t_color_depth, Isometry3::identity());
        // The simulated station's cameras deliver registered depth.
        let sim = StationConfig::builtin_sim().unwrap();
        assert!(sim.cameras.iter().all(|c| c.depth_sensor.is_none()));
        // A bad unit is refused, naming the camera.
        let text = geomvla_assets::ALOHA2_REAL_STATION.replacen("unit_m = 0.0001", "unit_m = 0", 1);
        let err = StationConfig::from_toml_str(&text, "rig.toml", None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("rig.toml") && err.contains("camera `wrist`: depth_sensor: unit_m"),
            "{err}"
        );
    }

    #[test]
    fn missing_camera_field_names_file_and_field() {
        let text = geomvla_assets::ALOHA2_SIM_STATION.replacen("fy = 460.0\n", "", 1);
        let err = StationConfig::from_toml_str(&text, "my_station.toml", None)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("my_station.toml:") && err.contains("fy"),
            "{err}"
        );
    }

    #[test]
    fn unknown_arm_and_bad_urdf_are_reported() {
        let text = geomvla_assets::ALOHA2_SIM_STATION
            .replace("attached_to = \"right\"", "attached_to = \"left\"");
        let err = StationConfig::from_toml_str(&text, "s.toml", None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown arm `left`"), "{err}");
        let text = geomvla_assets::ALOHA2_SIM_STATION.replace("../urdf/vx300s.urdf", "nope.urdf");
        let err = StationConfig::from_toml_str(&text, "s.toml", None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("s.toml") && err.contains("nope.urdf"), "{err}");
    }

    #[test]
    fn gripper_mapping_reproduces_aloha2_ends() {
        let g = StationConfig::builtin_sim().unwrap().arms[0].gripper;
        assert!((g.leader_to_follower(0.8298) - 1.6214).abs() < 1e-12);
        assert!((g.leader_to_follower(-0.0552) - 0.6197).abs() < 1e-12);
        assert!((g.follower_to_finger(1.6214) - 0.037).abs() < 1e-12);
        assert!((g.leader_unnormalize(g.leader_normalize(0.3)) - 0.3).abs() < 1e-12);
    }
}
