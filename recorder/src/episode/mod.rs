//! Episodes as MCAP files that Foxglove and Rerun open unchanged (DESIGN "MCAP episode
//! layout"): one `episode_NNNNNN.mcap` per demonstration, written by [`EpisodeWriter`] on its
//! own threads, read back by [`EpisodeReader`] (messages, per-step samples), repaired by
//! [`recover`] after a crash, and listed by a [`Session`] index.

pub mod error;
pub mod health;
pub mod messages;
pub mod meta;
pub mod reader;
pub mod recover;
pub mod schema;
pub mod session;
pub mod step;
pub mod topics;
pub mod writer;

pub use error::EpisodeError;
pub use health::{HEALTHY_FRACTION, Health};
pub use messages::{BodyPose, Transform, arm_base_frame_id, camera_frame_id};
pub use meta::{CameraSpec, EPISODE_METADATA, EpisodeMeta, EpisodeStatus};
pub use reader::{ChannelInfo, EpisodeReader, Messages, RawMessage};
pub use recover::{RecoveryReport, recover};
pub use session::{INDEX_FILE, IndexEntry, Session};
pub use step::{ArmStep, DecodedFrame, Step, Steps};
pub use writer::{
    ArmSample, EpisodeAttachment, EpisodeSummary, EpisodeWriter, Tick, WriterOptions,
};
