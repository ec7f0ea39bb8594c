//! `geomvla sim render`: one still of every simulated camera for a task layout.

use crate::images::write_frame_pngs;
use anyhow::{Context, Result};
use geomvla_recorder::sim::{SimWorld, StationCameras, Task};
use geomvla_recorder::station::StationConfig;
use std::path::{Path, PathBuf};

/// Renders every camera of `task`'s layout for `seed` into `out`; returns the files written.
pub fn render(station: StationConfig, task: Task, seed: u64, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let world = SimWorld::new(station, task.layout(seed));
    let mut cams = StationCameras::new(&world)?;
    let mut files = Vec::new();
    for (c, cam) in world.station.cameras.iter().enumerate() {
        let frame = cams.render(&world, c)?;
        files.extend(write_frame_pngs(&frame, out, &cam.name)?);
    }
    Ok(files)
}
