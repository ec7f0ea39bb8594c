//! The `geomvla.episode` MCAP metadata record: what was recorded, on which robot, and how it went.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::EpisodeError;
use super::health::Health;
use crate::station::pinhole::CameraIntrinsics;

/// Name of the MCAP metadata record that marks a geomvla episode.
pub const EPISODE_METADATA: &str = "geomvla.episode";

/// One camera of an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraSpec {
    /// Camera name as in the station config; topics are `/<name>/...`.
    pub name: String,
    /// Intrinsics written to `/<name>/calibration`.
    pub intrinsics: CameraIntrinsics,
    /// Whether the camera produces body-id images (simulated cameras).
    pub body_id: bool,
}

/// Where an episode file stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeStatus {
    /// Written at the start; the recorder had not finished (yet) when this record was written.
    Recording,
    /// Closed cleanly by `EpisodeWriter::finish`.
    Finished,
    /// Rewritten from a truncated file by `recover`.
    Recovered,
}

/// Contents of the `geomvla.episode` metadata record.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeMeta {
    /// Episode number within its session.
    pub episode: u32,
    /// Task name (for example `transfer_cube`).
    pub task: String,
    /// Natural-language instruction given to the policy.
    pub instruction: String,
    /// Robot name (for example `aloha2` or `aloha2-sim`).
    pub robot: String,
    /// Station name from the station config.
    pub station: String,
    /// Arm names in station-config order; topics `/follower_<arm>/...`, `/leader_<arm>/...`.
    pub arms: Vec<String>,
    /// Cameras in station-config order.
    pub cameras: Vec<CameraSpec>,
    /// Target control rate in Hz.
    pub control_hz: f64,
    /// Target camera rate in Hz.
    pub camera_fps: f64,
    /// Whether the file was closed cleanly.
    pub status: EpisodeStatus,
    /// Whether the demonstration succeeded; `None` while recording or after recovery.
    pub success: Option<bool>,
    /// Recording health; `None` while recording.
    pub health: Option<Health>,
}

impl EpisodeMeta {
    /// The record as MCAP metadata: plain strings, lists and structs as JSON.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("episode".into(), self.episode.to_string());
        m.insert("task".into(), self.task.clone());
        m.insert("instruction".into(), self.instruction.clone());
        m.insert("robot".into(), self.robot.clone());
        m.insert("station".into(), self.station.clone());
        m.insert("arms".into(), to_json(&self.arms));
        m.insert("cameras".into(), to_json(&self.cameras));
        m.insert("control_hz".into(), self.control_hz.to_string());
        m.insert("camera_fps".into(), self.camera_fps.to_string());
        m.insert(
            "status".into(),
            to_json(&self.status).trim_matches('"').into(),
        );
        m.insert(
            "success".into(),
            self.success.map(|s| s.to_string()).unwrap_or_default(),
        );
        m.insert(
            "health".into(),
            self.health.as_ref().map(to_json).unwrap_or_default(),
        );
        m
    }

    /// Parses the record read from `path`.
    pub fn from_metadata(path: &Path, m: &BTreeMap<String, String>) -> Result<Self, EpisodeError> {
        let bad = |key: &str, why: String| EpisodeError::Corrupt {
            path: path.to_path_buf(),
            offset: 0,
            message: format!("`{EPISODE_METADATA}` metadata field `{key}`: {why}"),
        };
        let get = |key: &str| {
            m.get(key)
                .map(String::as_str)
                .ok_or_else(|| bad(key, "missing".into()))
        };
        fn parse_json<T: serde::de::DeserializeOwned>(
            key: &str,
            s: &str,
            bad: &dyn Fn(&str, String) -> EpisodeError,
        ) -> Result<T, EpisodeError> {
            serde_json::from_str(s).map_err(|e| bad(key, e.to_string()))
        }
        let num = |key: &str| -> Result<f64, EpisodeError> {
            get(key)?.parse().map_err(|e| bad(key, format!("{e}")))
        };
        let success = match get("success")? {
            "" => None,
            "true" => Some(true),
            "false" => Some(false),
            other => return Err(bad("success", format!("`{other}` is not true/false"))),
        };
        let health = match get("health")? {
            "" => None,
            s => Some(parse_json("health", s, &bad)?),
        };
        Ok(Self {
            episode: get("episode")?
                .parse()
                .map_err(|e| bad("episode", format!("{e}")))?,
            task: get("task")?.into(),
            instruction: get("instruction")?.into(),
            robot: get("robot")?.into(),
            station: get("station")?.into(),
            arms: parse_json("arms", get("arms")?, &bad)?,
            cameras: parse_json("cameras", get("cameras")?, &bad)?,
            control_hz: num("control_hz")?,
            camera_fps: num("camera_fps")?,
            status: parse_json("status", &format!("\"{}\"", get("status")?), &bad)?,
            success,
            health,
        })
    }
}

/// Compact JSON of plain data (cannot fail for these types).
fn to_json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("plain data serializes to JSON")
}
