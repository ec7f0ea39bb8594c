//! Shared setup of the training-sample tests: one scripted episode recorded once per test
//! binary, the sample options the tests use, the episode's samples with simulator tracks, and
//! what the tests read back from the episode on their own.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use geomvla_model::train::Sample;
use geomvla_recorder::episode::messages::body_poses_from_msg;
use geomvla_recorder::episode::schema::{geomvla, stamp_ns};
use geomvla_recorder::episode::{EpisodeReader, Step, topics};
use geomvla_recorder::sim::BodyPose;
use geomvla_viewer::training_samples::{ActionSource, SampleOptions, TrackSource, episode_samples};
use nalgebra::Isometry3;

use crate::fixture::record_episode;

/// Steps of a sample's action chunk.
pub const ACTION_HORIZON: usize = 12;
/// Future steps of a sample's tracks.
pub const TRACK_HORIZON: usize = 4;
/// Front frames between two track steps.
pub const TRACK_STRIDE: usize = 3;
/// One sample every this many front frames.
pub const FRAME_STRIDE: usize = 5;

/// One 4 s scripted episode (the gripper closes on the block after about 2.7 s) for every test
/// (recorded once per test binary, in a folder named after it: `training_samples_episode`, …).
pub fn episode() -> &'static Path {
    static EPISODE: OnceLock<PathBuf> = OnceLock::new();
    EPISODE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(concat!(env!("CARGO_CRATE_NAME"), "_episode"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        record_episode(&dir, 4.0)
    })
}

/// The tests' sample options: the three views, one arm, the follower's actions, `tracks`.
pub fn options(tracks: TrackSource) -> SampleOptions {
    SampleOptions {
        views: vec!["front".into(), "back".into(), "wrist".into()],
        arms: 1,
        action_horizon: ACTION_HORIZON,
        anchor_grid: 20,
        track_horizon: TRACK_HORIZON,
        track_stride: TRACK_STRIDE,
        frame_stride: FRAME_STRIDE,
        tracks,
        actions: ActionSource::Follower,
        patch_grid: None,
        objects: false,
    }
}

/// The episode's samples with simulator tracks (built once).
pub fn sim_samples() -> &'static [Sample] {
    static SAMPLES: OnceLock<Vec<Sample>> = OnceLock::new();
    SAMPLES.get_or_init(|| episode_samples(episode(), &options(TrackSource::Simulator)).unwrap())
}

/// What the test reads back on its own: every step, and per distinct front frame the first
/// step showing it.
pub struct Recorded {
    /// Every step of the episode.
    pub steps: Vec<Step>,
    /// Per distinct front frame, the first step showing it.
    pub front: Vec<usize>,
    /// The recorded body poses (base frame) by stamp, ns.
    pub bodies: BTreeMap<u64, Vec<BodyPose>>,
}

/// Per distinct front frame, the first step showing it.
pub fn front_steps(steps: &[Step]) -> Vec<usize> {
    let mut front = Vec::new();
    let mut last = None;
    for (i, s) in steps.iter().enumerate() {
        let f = s.frames.iter().find(|f| f.frame.camera == "front").unwrap();
        if last != Some(f.frame.stamp_ns) {
            front.push(i);
            last = Some(f.frame.stamp_ns);
        }
    }
    front
}

/// What the tests read back from [`episode`] (read once).
pub fn recorded() -> &'static Recorded {
    static RECORDED: OnceLock<Recorded> = OnceLock::new();
    RECORDED.get_or_init(|| {
        let reader = EpisodeReader::open(episode()).unwrap();
        let steps: Vec<Step> = reader.steps().collect::<Result<_, _>>().unwrap();
        let front = front_steps(&steps);
        let mut bodies = BTreeMap::new();
        for m in reader.messages() {
            let m = m.unwrap();
            if m.channel.topic == topics::BODY_POSES {
                let msg: geomvla::BodyPoses = m.decode(episode()).unwrap();
                assert_eq!(msg.frame_id, "base");
                let poses = body_poses_from_msg(&msg)
                    .unwrap()
                    .into_iter()
                    .map(|b| BodyPose {
                        id: b.id,
                        name: b.name,
                        pose: b.t_frame_body,
                    })
                    .collect();
                bodies.insert(stamp_ns(msg.timestamp.as_ref().unwrap()), poses);
            }
        }
        Recorded {
            steps,
            front,
            bodies,
        }
    })
}

impl Recorded {
    /// Stamp (ns) of front frame `t`.
    pub fn front_stamp(&self, t: usize) -> u64 {
        let s = &self.steps[self.front[t]];
        s.frames
            .iter()
            .find(|f| f.frame.camera == "front")
            .unwrap()
            .frame
            .stamp_ns
    }

    /// `T_base_body` of `body` at front frame `t` (the body-pose message stamped exactly then).
    pub fn body_pose(&self, t: usize, body: u16) -> Isometry3<f64> {
        let stamp = self.front_stamp(t);
        let poses = self
            .bodies
            .get(&stamp)
            .unwrap_or_else(|| panic!("no body poses stamped {stamp} (front frame {t})"));
        poses.iter().find(|b| b.id == body).unwrap().pose
    }
}
