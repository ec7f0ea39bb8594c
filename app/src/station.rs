//! The station a command runs on: the file given with `--station`, or the built-in simulated
//! ALOHA2 station (one place for the CLI's commands and the GUI).

use anyhow::Result;
use geomvla_recorder::station::StationConfig;
use std::path::Path;

/// The station from `--station`, else the built-in simulated ALOHA2 station.
pub fn load_station(path: Option<&Path>) -> Result<StationConfig> {
    Ok(match path {
        Some(p) => StationConfig::load(p)?,
        None => StationConfig::builtin_sim()?,
    })
}
