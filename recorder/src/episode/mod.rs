//! Episodes as MCAP files that Foxglove and Rerun open unchanged (the layout below): one
//! `episode_NNNNNN.mcap` per demonstration, written by [`EpisodeWriter`] on its own threads,
//! read back by [`EpisodeReader`] (messages, per-step samples), repaired by [`recover()`] after a
//! crash, and listed by a [`Session`] index.
//!
//! | topic | schema |
//! |---|---|
//! | `/<cam>/color` | `foxglove.CompressedImage` (JPEG) |
//! | `/<cam>/depth` | `foxglove.RawImage` (`16UC1`, millimetres, little-endian) |
//! | `/<cam>/calibration` | `foxglove.CameraCalibration` (one per frame) |
//! | `/<cam>/body_id` | `foxglove.RawImage` (`mono16`, simulated cameras only) |
//! | `/tf` | `foxglove.FrameTransforms` |
//! | `/follower_<arm>/joint_states`, `/leader_<arm>/joint_states` | `foxglove.JointStates` |
//! | `/<arm>/ee_pose` | `foxglove.PoseInFrame` (`T_base_ee`, frame `<arm>_base`) |
//! | `/action` | `geomvla.Action` (joint targets of every arm) |
//! | `/sim/body_poses` | `geomvla.BodyPoses` |
//!
//! The `geomvla.episode` metadata record ([`EpisodeMeta`]) is written at the start (status
//! `recording`) and again by [`EpisodeWriter::finish`] (status `finished`, success, health);
//! URDFs and the station config are attachments. Images and calibration use the frame id
//! [`camera_frame_id`]; publish camera poses on `/tf` with that child frame.
//!
//! ```no_run
//! use geomvla_recorder::episode::*;
//! # fn demo(meta: EpisodeMeta, tick: Tick, frame: geomvla_recorder::station::frame::RgbdFrame)
//! #     -> Result<(), EpisodeError> {
//! let mut session = Session::create("/data/sessions/today")?;
//! let n = session.next_episode()?;
//! let mut writer = EpisodeWriter::create(&session.episode_path(n), meta, &[], Default::default())?;
//! writer.record_tick(tick)?; // never blocks; Ok(false) = dropped (queue full)
//! writer.record_frame(frame)?;
//! let summary = writer.finish(true, None)?;
//! session.add(IndexEntry::from_summary(&summary))?;
//!
//! let reader = EpisodeReader::open(session.episode_path(n))?;
//! for step in reader.steps() {
//!     let step = step?;
//!     println!("{} {:?}", step.stamp_ns, step.arms[0].follower.position);
//! }
//! # Ok(())
//! # }
//! ```

mod chunk_decode;
pub mod error;
pub mod health;
pub mod jpeg;
pub mod live_tap;
mod mcap_file;
pub mod messages;
pub mod meta;
mod pipeline;
mod raw_message;
pub mod reader;
mod reader_chunks;
mod reader_merge;
mod reader_scan;
mod record_bounds;
pub mod recover;
mod resync;
pub mod schema;
pub mod session;
pub mod sink;
pub mod station;
pub mod step;
pub mod tick;
pub mod topics;
pub mod writer;

pub use error::EpisodeError;
pub use health::{HEALTHY_FRACTION, Health, MAX_GAP_PERIODS};
pub use live_tap::{LiveFeed, LiveTap, live_tap};
pub use mcap_file::EpisodeAttachment;
pub use messages::{BodyPose, Transform, arm_base_frame_id, camera_frame_id};
pub use meta::{CameraSpec, EPISODE_METADATA, EpisodeMeta, EpisodeStatus};
pub use reader::{ChannelInfo, EpisodeReader, Messages, RawMessage};
pub use recover::{RecoveryReport, recover};
pub use session::{INDEX_FILE, IndexEntry, Session};
pub use sink::RecordingSink;
pub use step::{ArmStep, DecodedFrame, Step, Steps};
pub use tick::{ArmSample, Tick};
pub use writer::{EpisodeSummary, EpisodeWriter, WriterOptions};
