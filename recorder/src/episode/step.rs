//! Per-step samples of an episode: at every control tick, the joint states, action and
//! end-effector pose of every arm, and the RGB-D frame nearest in time of every camera.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use nalgebra::Isometry3;

use super::error::EpisodeError;
use super::messages::{
    BODY_ID_ENCODING, DEPTH_ENCODING, Transform, action_for_arm, decode_color, ee_pose_from_msg,
    intrinsics_from_msg, joint_state_from_msg, transforms_from_msg, u16_image_from_msg,
};
use super::reader::{EpisodeReader, Messages, RawMessage};
use super::schema::geomvla;
use super::schema::{foxglove, stamp_ns};
use super::topics;
use crate::station::arm::{JOINTS, JointState};
use crate::station::frame::RgbdFrame;
use crate::station::pinhole::CameraIntrinsics;

/// How long a step waits for a later frame of a camera before it takes the best one so far
/// (a camera that stopped must not hold back every later step).
const FRAME_WAIT_NS: u64 = 1_000_000_000;

/// A camera frame read back: colour decoded from JPEG (lossy), depth and body ids exact.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodedFrame {
    /// The frame (`body_id` empty when the camera records none).
    pub frame: RgbdFrame,
    /// Intrinsics from `/<cam>/calibration` (depth range from the episode metadata).
    pub intrinsics: CameraIntrinsics,
}

/// One arm at one step.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmStep {
    /// Arm name.
    pub arm: String,
    /// Follower joint state at the tick.
    pub follower: JointState,
    /// Leader joint state at the tick (teleoperation only).
    pub leader: Option<JointState>,
    /// Joint targets sent at the tick.
    pub action: Option<[f64; JOINTS]>,
    /// `T_base_ee` at the tick.
    pub ee_pose: Option<Isometry3<f64>>,
}

/// Everything recorded at one control tick.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Tick time, nanoseconds.
    pub stamp_ns: u64,
    /// Arms in episode order; an arm whose follower state is missing at this tick is absent.
    pub arms: Vec<ArmStep>,
    /// Per camera (episode order), the complete frame nearest in time to the tick; cameras
    /// without any frame are absent. Consecutive steps share frames through the `Arc`.
    pub frames: Vec<Arc<DecodedFrame>>,
    /// Per child frame (sorted by child name), the latest `/tf` transform stamped at or before
    /// the tick, or the first one after it when none precedes it (for example camera
    /// extrinsics `T_world_<cam>_optical`).
    pub transforms: Vec<Transform>,
}

impl Step {
    /// The transform whose child frame is `child`, if `/tf` had one.
    pub fn transform(&self, child: &str) -> Option<&Transform> {
        self.transforms.iter().find(|t| t.child == child)
    }
}

/// What belongs to a step before it is complete.
#[derive(Default)]
struct PartialStep {
    follower: Vec<Option<JointState>>,
    leader: Vec<Option<JointState>>,
    action: Option<geomvla::Action>,
    ee_pose: Vec<Option<Isometry3<f64>>>,
}

/// The messages of one frame before decoding.
#[derive(Default)]
struct PartialFrame {
    color: Option<RawMessage>,
    depth: Option<RawMessage>,
    body_id: Option<RawMessage>,
    calibration: Option<RawMessage>,
}

/// The partial step at `t`, created empty for `n_arms` arms.
fn step_at(steps: &mut BTreeMap<u64, PartialStep>, t: u64, n_arms: usize) -> &mut PartialStep {
    steps.entry(t).or_insert_with(|| PartialStep {
        follower: vec![None; n_arms],
        leader: vec![None; n_arms],
        action: None,
        ee_pose: vec![None; n_arms],
    })
}

/// What a topic is, for the step assembler.
#[derive(Clone, Copy)]
enum Role {
    Follower(usize),
    Leader(usize),
    EePose(usize),
    Action,
    Color(usize),
    Depth(usize),
    BodyId(usize),
    Calibration(usize),
    Tf,
}

/// Iterator over the [`Step`]s of an episode, from [`EpisodeReader::steps`].
pub struct Steps<'r> {
    reader: &'r EpisodeReader,
    messages: Messages<'r>,
    roles: HashMap<String, Role>,
    steps: BTreeMap<u64, PartialStep>,
    frames: Vec<BTreeMap<u64, PartialFrame>>,
    decoded: Vec<Option<Arc<DecodedFrame>>>,
    /// `/tf` history per child frame, by stamp.
    tf: BTreeMap<String, BTreeMap<u64, Transform>>,
    now: u64,
    ended: bool,
}

impl EpisodeReader {
    /// The episode step by step, one [`Step`] per follower joint state of the first arm.
    pub fn steps(&self) -> Steps<'_> {
        self.steps_from(0)
    }

    /// Steps with tick time `>= start_ns` (frames before it are not considered).
    pub fn steps_from(&self, start_ns: u64) -> Steps<'_> {
        let meta = self.meta();
        let mut roles = HashMap::new();
        for (i, arm) in meta.arms.iter().enumerate() {
            roles.insert(topics::follower(arm), Role::Follower(i));
            roles.insert(topics::leader(arm), Role::Leader(i));
            roles.insert(topics::ee_pose(arm), Role::EePose(i));
        }
        roles.insert(topics::ACTION.to_string(), Role::Action);
        roles.insert(topics::TF.to_string(), Role::Tf);
        for (i, cam) in meta.cameras.iter().enumerate() {
            roles.insert(topics::color(&cam.name), Role::Color(i));
            roles.insert(topics::depth(&cam.name), Role::Depth(i));
            roles.insert(topics::body_id(&cam.name), Role::BodyId(i));
            roles.insert(topics::calibration(&cam.name), Role::Calibration(i));
        }
        let n_cams = meta.cameras.len();
        Steps {
            reader: self,
            messages: self.messages_from(start_ns),
            roles,
            steps: BTreeMap::new(),
            frames: (0..n_cams).map(|_| BTreeMap::new()).collect(),
            decoded: vec![None; n_cams],
            tf: BTreeMap::new(),
            now: 0,
            ended: false,
        }
    }
}

impl Steps<'_> {
    fn take(&mut self, msg: RawMessage) -> Result<(), EpisodeError> {
        self.now = msg.log_time;
        let Some(&role) = self.roles.get(&msg.channel.topic) else {
            return Ok(());
        };
        let reader = self.reader;
        let n_arms = reader.meta().arms.len();
        let path = reader.path();
        let t = msg.log_time;
        let steps = &mut self.steps;
        let malformed = |m: &RawMessage, message: String| EpisodeError::Decode {
            path: path.to_path_buf(),
            topic: m.channel.topic.clone(),
            stamp_ns: m.log_time,
            message,
        };
        let joint = |m: &RawMessage| -> Result<JointState, EpisodeError> {
            let js: foxglove::JointStates = m.decode(path)?;
            joint_state_from_msg(&js).map_err(|e| malformed(m, e))
        };
        match role {
            Role::Follower(i) => {
                step_at(steps, t, n_arms).follower[i] = Some(joint(&msg)?);
            }
            Role::Leader(i) => {
                step_at(steps, t, n_arms).leader[i] = Some(joint(&msg)?);
            }
            Role::EePose(i) => {
                let p: foxglove::PoseInFrame = msg.decode(path)?;
                let pose = ee_pose_from_msg(&p).map_err(|e| malformed(&msg, e))?;
                step_at(steps, t, n_arms).ee_pose[i] = Some(pose);
            }
            Role::Action => {
                step_at(steps, t, n_arms).action = Some(msg.decode::<geomvla::Action>(path)?);
            }
            Role::Color(c) => self.frames[c].entry(t).or_default().color = Some(msg),
            Role::Depth(c) => self.frames[c].entry(t).or_default().depth = Some(msg),
            Role::BodyId(c) => self.frames[c].entry(t).or_default().body_id = Some(msg),
            Role::Calibration(c) => self.frames[c].entry(t).or_default().calibration = Some(msg),
            Role::Tf => {
                let tf: foxglove::FrameTransforms = msg.decode(path)?;
                let transforms = transforms_from_msg(&tf).map_err(|e| malformed(&msg, e))?;
                for (ft, tr) in tf.transforms.iter().zip(transforms) {
                    let stamp = ft.timestamp.as_ref().map_or(t, stamp_ns);
                    self.tf
                        .entry(tr.child.clone())
                        .or_default()
                        .insert(stamp, tr);
                }
            }
        }
        Ok(())
    }

    /// Whether everything stamped `t` has been read.
    fn passed(&self, t: u64) -> bool {
        self.ended || self.now > t
    }

    /// The oldest step if it can be emitted now.
    fn ready(&mut self) -> Result<Option<Step>, EpisodeError> {
        loop {
            let Some((&t, _)) = self.steps.iter().next() else {
                return Ok(None);
            };
            if !self.passed(t) {
                return Ok(None);
            }
            // Every camera needs a complete frame at or after t, unless the stream ended or the
            // camera has been silent for FRAME_WAIT_NS.
            let waited = self.now > t.saturating_add(FRAME_WAIT_NS);
            for c in 0..self.frames.len() {
                let later = self.frames[c]
                    .range(t..)
                    .any(|(&s, f)| self.passed(s) && f.color.is_some() && f.depth.is_some());
                if !later && !self.ended && !waited {
                    return Ok(None);
                }
            }
            let partial = self.steps.remove(&t).expect("present");
            let Some(step) = self.assemble(t, partial)? else {
                continue; // no follower state of the first arm: not a tick
            };
            return Ok(Some(step));
        }
    }

    fn assemble(&mut self, t: u64, p: PartialStep) -> Result<Option<Step>, EpisodeError> {
        if p.follower.first().is_none_or(|f| f.is_none()) {
            return Ok(None);
        }
        let meta = self.reader.meta();
        let mut arms = Vec::with_capacity(meta.arms.len());
        for (i, arm) in meta.arms.iter().enumerate() {
            let Some(follower) = p.follower[i] else {
                continue;
            };
            // An action recorded at this tick that lacks this arm or has the wrong number
            // of targets is malformed, not "no action".
            let action = p
                .action
                .as_ref()
                .map(|a| action_for_arm(a, arm))
                .transpose()
                .map_err(|message| EpisodeError::Decode {
                    path: self.reader.path().to_path_buf(),
                    topic: topics::ACTION.to_string(),
                    stamp_ns: t,
                    message,
                })?;
            arms.push(ArmStep {
                arm: arm.clone(),
                follower,
                leader: p.leader[i],
                action,
                ee_pose: p.ee_pose[i],
            });
        }
        let mut frames = Vec::new();
        for c in 0..self.frames.len() {
            if let Some(f) = self.nearest_frame(c, t)? {
                frames.push(f);
            }
        }
        let mut transforms = Vec::new();
        for history in self.tf.values_mut() {
            let chosen = history
                .range(..=t)
                .next_back()
                .or_else(|| history.range(t..).next())
                .map(|(&s, tr)| (s, tr.clone()));
            if let Some((s, tr)) = chosen {
                // Older entries can never be chosen for a later tick.
                *history = history.split_off(&s);
                transforms.push(tr);
            }
        }
        Ok(Some(Step {
            stamp_ns: t,
            arms,
            frames,
            transforms,
        }))
    }

    /// The complete frame of camera `c` nearest to `t`, decoded (cached across steps); frames
    /// older than it are dropped.
    fn nearest_frame(
        &mut self,
        c: usize,
        t: u64,
    ) -> Result<Option<Arc<DecodedFrame>>, EpisodeError> {
        let complete = |f: &PartialFrame| f.color.is_some() && f.depth.is_some();
        let before = self.frames[c]
            .range(..=t)
            .rev()
            .find(|(_, f)| complete(f))
            .map(|(&s, _)| s);
        let after = self.frames[c]
            .range(t..)
            .find(|(s, f)| complete(f) && self.passed(**s))
            .map(|(&s, _)| s);
        let best = match (before, after) {
            (Some(b), Some(a)) => Some(if t - b <= a - t { b } else { a }),
            (b, a) => b.or(a),
        };
        let Some(s) = best else {
            return Ok(None);
        };
        // Frames before the chosen one can never be nearest to a later tick.
        let keep = self.frames[c].split_off(&s);
        self.frames[c] = keep;
        if let Some(d) = &self.decoded[c]
            && d.frame.stamp_ns == s
        {
            return Ok(Some(d.clone()));
        }
        let d = Arc::new(self.decode_frame(c, s)?);
        self.decoded[c] = Some(d.clone());
        Ok(Some(d))
    }

    fn decode_frame(&self, c: usize, s: u64) -> Result<DecodedFrame, EpisodeError> {
        let path = self.reader.path();
        let spec = &self.reader.meta().cameras[c];
        let f = &self.frames[c][&s];
        let color_msg = f.color.as_ref().expect("complete");
        let depth_msg = f.depth.as_ref().expect("complete");
        let bad = |m: &RawMessage, message: String| EpisodeError::Decode {
            path: path.to_path_buf(),
            topic: m.channel.topic.clone(),
            stamp_ns: m.log_time,
            message,
        };
        let jpeg: foxglove::CompressedImage = color_msg.decode(path)?;
        let (w, h, color) = decode_color(&jpeg).map_err(|e| bad(color_msg, e))?;
        let raw: foxglove::RawImage = depth_msg.decode(path)?;
        let depth_mm = u16_image_from_msg(&raw, DEPTH_ENCODING).map_err(|e| bad(depth_msg, e))?;
        if (raw.width, raw.height) != (w, h) {
            return Err(bad(
                depth_msg,
                format!("depth is {}×{}, colour {w}×{h}", raw.width, raw.height),
            ));
        }
        let body_id = match &f.body_id {
            Some(m) => {
                let raw: foxglove::RawImage = m.decode(path)?;
                u16_image_from_msg(&raw, BODY_ID_ENCODING).map_err(|e| bad(m, e))?
            }
            None => Vec::new(),
        };
        let k = &spec.intrinsics;
        let intrinsics = match &f.calibration {
            Some(m) => {
                let cal: foxglove::CameraCalibration = m.decode(path)?;
                intrinsics_from_msg(&cal, k.depth_min, k.depth_max).map_err(|e| bad(m, e))?
            }
            None => *k,
        };
        Ok(DecodedFrame {
            frame: RgbdFrame {
                camera: spec.name.clone(),
                stamp_ns: s,
                width: w,
                height: h,
                color,
                depth_mm,
                body_id,
            },
            intrinsics,
        })
    }
}

impl Iterator for Steps<'_> {
    type Item = Result<Step, EpisodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            match self.ready() {
                Ok(Some(step)) => return Some(Ok(step)),
                Ok(None) if self.ended => return None,
                Ok(None) => {}
                Err(e) => {
                    self.ended = true;
                    self.steps.clear();
                    return Some(Err(e));
                }
            }
            match self.messages.next() {
                Some(Ok(msg)) => {
                    if let Err(e) = self.take(msg) {
                        self.ended = true;
                        self.steps.clear();
                        return Some(Err(e));
                    }
                }
                Some(Err(e)) => {
                    self.ended = true;
                    self.steps.clear();
                    return Some(Err(e));
                }
                None => self.ended = true,
            }
        }
    }
}
