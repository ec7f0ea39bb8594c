//! Writing camera frames as PNG files a person can look at.

use anyhow::{Context, Result};
use geomvla_recorder::sim::raster::depth_colormap;
use geomvla_recorder::station::frame::RgbdFrame;
use std::path::{Path, PathBuf};

/// Writes `<dir>/<stem>_color.png` and `<dir>/<stem>_depth.png` (depth colour-mapped from the
/// frame's nearest to farthest valid value, invalid pixels black). Returns the two paths.
pub fn write_frame_pngs(frame: &RgbdFrame, dir: &Path, stem: &str) -> Result<[PathBuf; 2]> {
    let color_path = dir.join(format!("{stem}_color.png"));
    let depth_path = dir.join(format!("{stem}_depth.png"));
    image::save_buffer(
        &color_path,
        &frame.color,
        frame.width,
        frame.height,
        image::ColorType::Rgb8,
    )
    .with_context(|| format!("writing {}", color_path.display()))?;
    let valid = frame.depth_mm.iter().copied().filter(|&d| d != 0);
    let lo = valid.clone().min().unwrap_or(0);
    let hi = valid.max().unwrap_or(1).max(lo + 1);
    let depth_rgb = depth_colormap(&frame.depth_mm, lo, hi);
    image::save_buffer(
        &depth_path,
        &depth_rgb,
        frame.width,
        frame.height,
        image::ColorType::Rgb8,
    )
    .with_context(|| format!("writing {}", depth_path.display()))?;
    Ok([color_path, depth_path])
}
