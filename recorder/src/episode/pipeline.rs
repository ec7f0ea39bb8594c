//! The threads behind an [`super::EpisodeWriter`]: encoders turn queued items into protobuf
//! messages (JPEG included), one writer thread appends them to zstd chunks.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use mcap::Writer;
use mcap::records::MessageHeader;
use prost::{Message, Name};

use super::error::EpisodeError;
use super::mcap_file::{finish_file, write_episode_meta};
use super::messages::{
    BODY_ID_ENCODING, BodyPose, DEPTH_ENCODING, Transform, action_msg, body_poses_msg,
    calibration_msg, ee_pose_msg, joint_states_msg, jpeg_msg, transforms_msg, u16_image_msg,
};
use super::meta::EpisodeMeta;
use super::schema::{PROTOBUF, descriptor_set, foxglove, geomvla};
use super::tick::Tick;
use super::topics;
use crate::station::frame::RgbdFrame;

/// What the writer thread returns: messages written and their time bounds.
pub(super) type WriteResult = Result<(u64, Option<(u64, u64)>), EpisodeError>;

/// Work for the encoder threads.
pub(super) enum Job {
    Tick(Tick),
    Frame(RgbdFrame),
    Transforms(u64, Vec<Transform>),
    Bodies(u64, String, Vec<BodyPose>),
}

/// Work for the writer thread.
pub(super) enum Out {
    Messages(Vec<(u16, u64, Vec<u8>)>),
    Failed(String),
    Finish(Box<EpisodeMeta>),
}

/// Channel ids of every topic of the episode.
#[derive(Debug, Default)]
pub(super) struct Channels {
    color: HashMap<String, u16>,
    depth: HashMap<String, u16>,
    calibration: HashMap<String, u16>,
    body_id: HashMap<String, u16>,
    follower: Vec<u16>,
    leader: Vec<u16>,
    ee_pose: Vec<u16>,
    tf: u16,
    action: u16,
    body_poses: u16,
}

pub(super) fn register_channels(
    w: &mut Writer<BufWriter<File>>,
    meta: &EpisodeMeta,
) -> mcap::McapResult<Channels> {
    let mut schema_ids: HashMap<String, u16> = HashMap::new();
    let mut add = |w: &mut Writer<BufWriter<File>>, topic: &str, schema: String| {
        let id = match schema_ids.get(&schema) {
            Some(&id) => id,
            None => {
                let data = descriptor_set(&schema).expect("schema compiled by build.rs");
                let id = w.add_schema(&schema, PROTOBUF, data)?;
                schema_ids.insert(schema, id);
                id
            }
        };
        w.add_channel(id, topic, PROTOBUF, &BTreeMap::new())
    };
    let mut c = Channels::default();
    for cam in &meta.cameras {
        let n = cam.name.clone();
        c.color.insert(
            n.clone(),
            add(
                w,
                &topics::color(&n),
                foxglove::CompressedImage::full_name(),
            )?,
        );
        c.depth.insert(
            n.clone(),
            add(w, &topics::depth(&n), foxglove::RawImage::full_name())?,
        );
        c.calibration.insert(
            n.clone(),
            add(
                w,
                &topics::calibration(&n),
                foxglove::CameraCalibration::full_name(),
            )?,
        );
        if cam.body_id {
            c.body_id.insert(
                n.clone(),
                add(w, &topics::body_id(&n), foxglove::RawImage::full_name())?,
            );
        }
    }
    c.tf = add(w, topics::TF, foxglove::FrameTransforms::full_name())?;
    for arm in &meta.arms {
        c.follower.push(add(
            w,
            &topics::follower(arm),
            foxglove::JointStates::full_name(),
        )?);
        c.leader.push(add(
            w,
            &topics::leader(arm),
            foxglove::JointStates::full_name(),
        )?);
        c.ee_pose.push(add(
            w,
            &topics::ee_pose(arm),
            foxglove::PoseInFrame::full_name(),
        )?);
    }
    c.action = add(w, topics::ACTION, geomvla::Action::full_name())?;
    c.body_poses = add(w, topics::BODY_POSES, geomvla::BodyPoses::full_name())?;
    Ok(c)
}

pub(super) fn encode_loop(
    rx: Receiver<Job>,
    tx: Sender<Out>,
    c: &Channels,
    meta: &EpisodeMeta,
    quality: u8,
) {
    for job in rx {
        let out = match encode(job, c, meta, quality) {
            Ok(msgs) => Out::Messages(msgs),
            Err(e) => Out::Failed(e),
        };
        if tx.send(out).is_err() {
            return;
        }
    }
}

fn encode(
    job: Job,
    c: &Channels,
    meta: &EpisodeMeta,
    quality: u8,
) -> Result<Vec<(u16, u64, Vec<u8>)>, String> {
    let arms = &meta.arms;
    let mut out = Vec::new();
    match job {
        Job::Tick(t) => {
            let s = t.stamp_ns;
            let mut targets = Vec::new();
            for (i, a) in t.arms.iter().enumerate() {
                out.push((
                    c.follower[i],
                    s,
                    joint_states_msg(s, &a.follower).encode_to_vec(),
                ));
                if let Some(l) = &a.leader {
                    out.push((c.leader[i], s, joint_states_msg(s, l).encode_to_vec()));
                }
                if let Some(p) = &a.ee_pose {
                    out.push((c.ee_pose[i], s, ee_pose_msg(s, &arms[i], p).encode_to_vec()));
                }
                if let Some(act) = &a.action {
                    targets.push((arms[i].as_str(), act));
                }
            }
            if !targets.is_empty() {
                out.push((c.action, s, action_msg(s, &targets).encode_to_vec()));
            }
        }
        Job::Frame(f) => {
            let (s, cam, w, h) = (f.stamp_ns, f.camera.as_str(), f.width, f.height);
            if let Some(spec) = meta.cameras.iter().find(|c| c.name == cam) {
                let calib = calibration_msg(s, cam, &spec.intrinsics);
                out.push((c.calibration[cam], s, calib.encode_to_vec()));
            }
            let jpeg = jpeg_msg(s, cam, &f.color, w, h, quality)?;
            out.push((c.color[cam], s, jpeg.encode_to_vec()));
            let depth = u16_image_msg(s, cam, &f.depth_mm, w, h, DEPTH_ENCODING);
            out.push((c.depth[cam], s, depth.encode_to_vec()));
            if let Some(&id) = c.body_id.get(cam)
                && !f.body_id.is_empty()
            {
                let ids = u16_image_msg(s, cam, &f.body_id, w, h, BODY_ID_ENCODING);
                out.push((id, s, ids.encode_to_vec()));
            }
        }
        Job::Transforms(s, t) => out.push((c.tf, s, transforms_msg(s, &t).encode_to_vec())),
        Job::Bodies(s, frame, b) => out.push((
            c.body_poses,
            s,
            body_poses_msg(s, &frame, &b).encode_to_vec(),
        )),
    }
    Ok(out)
}

/// Appends messages until told to finish (or every producer is gone), closing a chunk at
/// least every `interval`. Returns the message count and the time bounds.
pub(super) fn write_loop(
    mut w: Writer<BufWriter<File>>,
    rx: Receiver<Out>,
    interval: Duration,
    path: &Path,
) -> WriteResult {
    let mcap_err = |e| EpisodeError::mcap(path, e);
    let mut sequence: HashMap<u16, u32> = HashMap::new();
    let mut count = 0u64;
    let mut bounds: Option<(u64, u64)> = None;
    let mut deadline = Instant::now() + interval;
    let mut final_meta = None;
    loop {
        let wait = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(wait) {
            Ok(Out::Messages(msgs)) => {
                for (channel_id, log_time, data) in msgs {
                    let seq = sequence.entry(channel_id).or_insert(0);
                    *seq += 1;
                    let header = MessageHeader {
                        channel_id,
                        sequence: *seq,
                        log_time,
                        publish_time: log_time,
                    };
                    w.write_to_known_channel(&header, &data).map_err(mcap_err)?;
                    count += 1;
                    bounds = Some(bounds.map_or((log_time, log_time), |(a, b)| {
                        (a.min(log_time), b.max(log_time))
                    }));
                }
            }
            Ok(Out::Failed(message)) => {
                let _ = w.finish();
                return Err(EpisodeError::Invalid {
                    path: path.to_path_buf(),
                    message,
                });
            }
            Ok(Out::Finish(meta)) => {
                final_meta = Some(meta);
                break;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if Instant::now() >= deadline {
            w.flush().map_err(mcap_err)?;
            deadline = Instant::now() + interval;
        }
    }
    if let Some(meta) = final_meta {
        write_episode_meta(&mut w, &meta, path)?;
    }
    finish_file(w, path)?;
    Ok((count, bounds))
}
