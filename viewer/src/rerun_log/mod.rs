//! Rerun streaming: the entity layout ([`paths`]), the blueprint, the sinks and the
//! background [`Logger`] that turns [`crate::debug_frame::DebugFrame`]s into Rerun data.

pub mod blueprint;
pub mod frame_log;
pub mod logger;
pub mod paths;
pub mod sink;

pub use blueprint::blueprint;
pub use frame_log::{FrameLogOptions, FrameLogger, IMAGE_PLANE_DISTANCE_M};
pub use logger::{DEFAULT_QUEUE, Logger, LoggerStats};
pub use sink::{OpenedSink, SinkSpec, open_sink};
