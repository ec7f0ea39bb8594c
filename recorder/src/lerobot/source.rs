//! An episode read for export: its control ticks sampled onto the export's frame grid, and per
//! camera the recorded colour frame (and depth) nearest in time to each grid point.
//!
//! Grid point `i` lies at `t0 + i / fps`, `t0` being the first complete tick; the grid ends at
//! the last complete tick. The state and action of a grid point are those of the latest tick at
//! or before it (sample and hold: exactly what the robot measured and was sent at that time).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::error::ExportError;
use crate::episode::messages::{
    DEPTH_ENCODING, action_for_arm, joint_state_from_msg, u16_image_from_msg,
};
use crate::episode::schema::{foxglove, geomvla};
use crate::episode::{EpisodeMeta, EpisodeReader, topics};
use crate::station::arm::JOINTS;

/// One point of the export's frame grid.
#[derive(Clone, Debug, PartialEq)]
pub struct GridFrame {
    /// Grid time, nanoseconds (`t0 + i / fps`).
    pub stamp_ns: u64,
    /// The tick whose state and action it carries (the latest at or before `stamp_ns`).
    pub tick_ns: u64,
    /// Follower joint positions of every exported arm, in export order.
    pub state: Vec<f32>,
    /// Joint targets sent to every exported arm, in export order.
    pub action: Vec<f32>,
}

/// A recorded camera frame chosen for a grid point.
#[derive(Clone, Debug)]
pub struct SourceImage {
    /// Its stamp, nanoseconds.
    pub stamp_ns: u64,
    /// The compressed colour image as recorded (JPEG).
    pub color: Arc<Vec<u8>>,
    /// Depth in millimetres (row-major, `0` = invalid), when the export takes depth.
    pub depth_mm: Option<Arc<Vec<u16>>>,
}

/// An episode on the export's grid.
#[derive(Clone, Debug)]
pub struct SourceEpisode {
    /// The episode file.
    pub path: PathBuf,
    /// The instruction, exported as the LeRobot task.
    pub task: String,
    /// The grid points in order.
    pub frames: Vec<GridFrame>,
    /// Per exported camera (in the order asked), per grid point, the nearest recorded frame.
    pub images: Vec<Vec<SourceImage>>,
}

/// The arms of an episode in LeRobot's ALOHA order: `left` first, then `right`, then any other
/// arm by name.
pub fn export_arm_order(arms: &[String]) -> Vec<String> {
    let rank = |a: &String| match a.as_str() {
        "left" => 0,
        "right" => 1,
        _ => 2,
    };
    let mut out = arms.to_vec();
    out.sort_by(|a, b| rank(a).cmp(&rank(b)).then_with(|| a.cmp(b)));
    out
}

/// What a topic is to the export.
#[derive(Clone, Copy)]
enum Role {
    Follower(usize),
    Action,
    Color(usize),
    Depth(usize),
}

/// A camera's recorded frames by stamp.
#[derive(Default)]
struct CameraFrames {
    color: BTreeMap<u64, Arc<Vec<u8>>>,
    depth: BTreeMap<u64, Arc<Vec<u16>>>,
}

/// A control tick as read: follower positions per exported arm, and the action message.
#[derive(Default)]
struct Tick {
    follower: Vec<Option<[f64; JOINTS]>>,
    action: Option<geomvla::Action>,
}

/// Reads `path` onto a grid of `fps` frames per second, with the colour (and, with `depth`,
/// the depth) of `cameras`. Every camera must have frames in the episode.
pub fn read_episode(
    path: &Path,
    cameras: &[String],
    depth: bool,
    fps: u32,
) -> Result<SourceEpisode, ExportError> {
    let reader = EpisodeReader::open(path)?;
    let meta = reader.meta().clone();
    let arms = export_arm_order(&meta.arms);
    let mut roles = BTreeMap::new();
    for (i, arm) in arms.iter().enumerate() {
        roles.insert(topics::follower(arm), Role::Follower(i));
    }
    roles.insert(topics::ACTION.to_string(), Role::Action);
    for (c, cam) in cameras.iter().enumerate() {
        if !meta.cameras.iter().any(|s| &s.name == cam) {
            return Err(ExportError::input(
                path,
                format!(
                    "the episode has no camera `{cam}` (it has: {})",
                    camera_names(&meta)
                ),
            ));
        }
        roles.insert(topics::color(cam), Role::Color(c));
        if depth {
            roles.insert(topics::depth(cam), Role::Depth(c));
        }
    }

    let mut ticks: BTreeMap<u64, Tick> = BTreeMap::new();
    let mut frames: Vec<CameraFrames> = cameras.iter().map(|_| CameraFrames::default()).collect();
    for msg in reader.messages() {
        let msg = msg?;
        let Some(&role) = roles.get(&msg.channel.topic) else {
            continue;
        };
        let t = msg.log_time;
        let decode_err = |message: String| ExportError::Input {
            path: path.to_path_buf(),
            message: format!("{} at {t} ns: {message}", msg.channel.topic),
        };
        match role {
            Role::Follower(i) => {
                let js: foxglove::JointStates = msg.decode(path)?;
                let state = joint_state_from_msg(&js).map_err(decode_err)?;
                let tick = ticks.entry(t).or_default();
                tick.follower.resize(arms.len(), None);
                tick.follower[i] = Some(state.position);
            }
            Role::Action => {
                let a: geomvla::Action = msg.decode(path)?;
                ticks.entry(t).or_default().action = Some(a);
            }
            Role::Color(c) => {
                let img: foxglove::CompressedImage = msg.decode(path)?;
                frames[c].color.insert(t, Arc::new(img.data.to_vec()));
            }
            Role::Depth(c) => {
                let img: foxglove::RawImage = msg.decode(path)?;
                let mm = u16_image_from_msg(&img, DEPTH_ENCODING).map_err(decode_err)?;
                frames[c].depth.insert(t, Arc::new(mm));
            }
        }
    }

    // Complete ticks: every arm's follower state and its action. An action that lacks an
    // arm or has the wrong number of targets is malformed: an error naming it.
    let mut complete: Vec<(u64, Vec<f32>, Vec<f32>)> = Vec::new();
    'ticks: for (t, tick) in ticks {
        let Some(action) = tick.action else {
            continue;
        };
        let mut state = Vec::with_capacity(arms.len() * JOINTS);
        let mut targets = Vec::with_capacity(arms.len() * JOINTS);
        for (i, arm) in arms.iter().enumerate() {
            let Some(q) = tick.follower.get(i).copied().flatten() else {
                continue 'ticks;
            };
            state.extend(q.map(|v| v as f32));
            let a = action_for_arm(&action, arm).map_err(|message| ExportError::Input {
                path: path.to_path_buf(),
                message: format!("{} at {t} ns: {message}", topics::ACTION),
            })?;
            targets.extend(a.map(|v| v as f32));
        }
        complete.push((t, state, targets));
    }
    let (Some(first), Some(last)) = (complete.first(), complete.last()) else {
        return Err(ExportError::input(
            path,
            "no control tick with the follower state of every arm and an /action",
        ));
    };
    let (t0, t_end) = (first.0, last.0);
    for (c, cam) in cameras.iter().enumerate() {
        if frames[c].color.is_empty() {
            return Err(ExportError::input(
                path,
                format!("camera `{cam}` recorded no colour frame"),
            ));
        }
        if depth && frames[c].depth.is_empty() {
            return Err(ExportError::input(
                path,
                format!("camera `{cam}` recorded no depth (export without --depth)"),
            ));
        }
    }

    let mut grid = Vec::new();
    let mut k = 0; // index into `complete`: the latest tick at or before the grid time
    for i in 0u64.. {
        let stamp_ns = t0 + grid_offset_ns(i, fps);
        if stamp_ns > t_end {
            break;
        }
        while k + 1 < complete.len() && complete[k + 1].0 <= stamp_ns {
            k += 1;
        }
        let (tick_ns, state, action) = &complete[k];
        grid.push(GridFrame {
            stamp_ns,
            tick_ns: *tick_ns,
            state: state.clone(),
            action: action.clone(),
        });
    }
    let mut images = Vec::with_capacity(cameras.len());
    for (f, cam) in frames.iter().zip(cameras) {
        let mut chosen = Vec::with_capacity(grid.len());
        for g in &grid {
            let missing = || ExportError::input(path, format!("camera `{cam}` has no frames"));
            let (stamp_ns, color) = nearest(&f.color, g.stamp_ns).ok_or_else(missing)?;
            let depth_mm = match depth {
                true => Some(nearest(&f.depth, g.stamp_ns).ok_or_else(missing)?.1),
                false => None,
            };
            chosen.push(SourceImage {
                stamp_ns,
                color,
                depth_mm,
            });
        }
        images.push(chosen);
    }
    Ok(SourceEpisode {
        path: path.to_path_buf(),
        task: meta.instruction.clone(),
        frames: grid,
        images,
    })
}

/// `i / fps` seconds in nanoseconds, rounded.
pub fn grid_offset_ns(i: u64, fps: u32) -> u64 {
    (i * 1_000_000_000 + u64::from(fps) / 2) / u64::from(fps)
}

/// The entry nearest in time to `t` (the earlier one on a tie), if `map` has any.
fn nearest<T: Clone>(map: &BTreeMap<u64, T>, t: u64) -> Option<(u64, T)> {
    let before = map.range(..=t).next_back();
    let after = map.range(t..).next();
    let (s, v) = match (before, after) {
        (Some(b), Some(a)) if a.0 - t < t - b.0 => a,
        (Some(b), _) => b,
        (None, a) => a?,
    };
    Some((*s, v.clone()))
}

/// The camera names of an episode, comma separated.
pub fn camera_names(meta: &EpisodeMeta) -> String {
    meta.cameras
        .iter()
        .map(|c| c.name.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}
