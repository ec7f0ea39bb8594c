//! The station an episode was recorded on, rebuilt from its attachments.

use std::path::Path;

use super::error::EpisodeError;
use super::reader::EpisodeReader;
use crate::station::{StationConfig, read_asset};

/// Name of the station config attachment written by the recorder.
pub const STATION_ATTACHMENT: &str = "station.toml";

impl EpisodeReader {
    /// The station config stored in the episode, with its URDFs read from the episode's own
    /// attachments (by file name), falling back to the embedded assets.
    pub fn station(&self) -> Result<StationConfig, EpisodeError> {
        let path = self.path().to_path_buf();
        let invalid = |message: String| EpisodeError::Invalid {
            path: path.clone(),
            message,
        };
        let toml = self
            .attachments()
            .iter()
            .find(|a| a.name == STATION_ATTACHMENT)
            .ok_or_else(|| invalid(format!("no `{STATION_ATTACHMENT}` attachment")))?;
        let text = String::from_utf8(toml.data.clone())
            .map_err(|_| invalid(format!("attachment `{STATION_ATTACHMENT}` is not UTF-8")))?;
        let resolve = |rel: &str| {
            let name = Path::new(rel)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned());
            match self
                .attachments()
                .iter()
                .find(|a| Some(&a.name) == name.as_ref())
            {
                Some(a) => String::from_utf8(a.data.clone())
                    .map(|t| (t, format!("{}#{}", path.display(), a.name)))
                    .map_err(|_| format!("attachment `{}` is not UTF-8", a.name)),
                None => read_asset(rel, None),
            }
        };
        let origin = format!("{}#{STATION_ATTACHMENT}", path.display());
        StationConfig::from_toml_str_with(&text, &origin, &resolve)
            .map_err(|e| invalid(format!("station config: {e}")))
    }
}
