//! What an [`EpisodeReader`](super::EpisodeReader) hands out: a channel with what was recorded
//! on it ([`ChannelInfo`]), and one message of it ([`RawMessage`]), decoded to its typed
//! protobuf message on demand.

use std::path::Path;
use std::sync::Arc;

use prost::{Message, Name};

use super::error::EpisodeError;

/// A channel of an episode with what was recorded on it.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic, for example `/cam_high/color`.
    pub topic: String,
    /// Schema name, for example `foxglove.CompressedImage`.
    pub schema_name: String,
    /// Schema encoding (`protobuf`).
    pub schema_encoding: String,
    /// Serialized schema (for protobuf: a `FileDescriptorSet`).
    pub schema_data: Vec<u8>,
    /// Message encoding (`protobuf`).
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
    /// Log time of the first message, nanoseconds (0 when empty).
    pub first_ns: u64,
    /// Log time of the last message, nanoseconds (0 when empty).
    pub last_ns: u64,
}

impl ChannelInfo {
    /// Mean message rate in Hz, `(n - 1) / (last - first)`; 0 with fewer than two messages.
    pub fn rate_hz(&self) -> f64 {
        if self.message_count < 2 || self.last_ns <= self.first_ns {
            return 0.0;
        }
        (self.message_count - 1) as f64 / ((self.last_ns - self.first_ns) as f64 / 1e9)
    }
}

/// One message with its channel.
#[derive(Clone, Debug)]
pub struct RawMessage {
    /// The channel it was recorded on.
    pub channel: Arc<ChannelInfo>,
    /// Per-channel sequence number.
    pub sequence: u32,
    /// Log time, nanoseconds.
    pub log_time: u64,
    /// Serialized protobuf message.
    pub data: Vec<u8>,
}

impl RawMessage {
    /// Decodes the message as `M`, which must be the channel's schema.
    pub fn decode<M: Message + Name + Default>(&self, path: &Path) -> Result<M, EpisodeError> {
        let err = |message: String| EpisodeError::Decode {
            path: path.to_path_buf(),
            topic: self.channel.topic.clone(),
            stamp_ns: self.log_time,
            message,
        };
        if self.channel.schema_name != M::full_name() {
            return Err(err(format!(
                "schema is `{}`, not `{}`",
                self.channel.schema_name,
                M::full_name()
            )));
        }
        M::decode(self.data.as_slice()).map_err(|e| err(e.to_string()))
    }
}
