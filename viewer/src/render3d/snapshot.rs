//! Headless snapshots of a debug frame: the 3D scene from the fixed virtual cameras and the
//! camera panels (colour and colour-mapped depth), as PNG files.

use super::Render3dError;
use super::camera::{VirtualCamera, snapshot_cameras};
use super::gpu::Gpu;
use super::offscreen::OffscreenRenderer;
use super::scene::{Layers, Scene3d};
use crate::debug_frame::{CameraFrame, DebugFrame};
use geomvla_recorder::sim::raster::depth_colormap;
use std::path::{Path, PathBuf};

/// Size of the 3D snapshot images.
pub const SNAPSHOT_SIZE: (u32, u32) = (800, 600);

/// Renders snapshots; keeps its device between frames.
pub struct Snapshotter {
    renderer: OffscreenRenderer,
    cameras: Vec<(&'static str, VirtualCamera)>,
}

impl Snapshotter {
    /// A snapshotter of `width × height` 3D views on the headless device.
    pub fn new(width: u32, height: u32) -> Result<Self, Render3dError> {
        Ok(Self {
            renderer: OffscreenRenderer::new(Gpu::headless()?, width, height),
            cameras: snapshot_cameras(),
        })
    }

    /// The 3D views of `frame` (every layer), one per fixed camera: `(camera name, image)`.
    pub fn views(
        &mut self,
        frame: &DebugFrame,
    ) -> Result<Vec<(&'static str, image::RgbaImage)>, Render3dError> {
        let scene = Scene3d::from_frame(frame, &Layers::default());
        self.cameras
            .iter()
            .map(|(name, cam)| Ok((*name, self.renderer.render(&scene, cam)?)))
            .collect()
    }

    /// Writes `view_<camera>.png` per fixed camera and `camera_<name>_{color,depth}.png` per
    /// station camera into `out` (created); returns the files written.
    pub fn write(&mut self, frame: &DebugFrame, out: &Path) -> Result<Vec<PathBuf>, Render3dError> {
        std::fs::create_dir_all(out).map_err(|source| Render3dError::Io {
            path: out.to_path_buf(),
            source,
        })?;
        let mut files = Vec::new();
        for (name, img) in self.views(frame)? {
            let path = out.join(format!("view_{name}.png"));
            img.save(&path).map_err(|source| Render3dError::Write {
                path: path.clone(),
                source,
            })?;
            files.push(path);
        }
        for c in &frame.cameras {
            let (w, h) = (c.intrinsics.width, c.intrinsics.height);
            for (kind, rgb) in [("color", c.rgb.clone()), ("depth", depth_panel(c))] {
                let path = out.join(format!("camera_{}_{kind}.png", c.name));
                image::save_buffer(&path, &rgb, w, h, image::ColorType::Rgb8).map_err(
                    |source| Render3dError::Write {
                        path: path.clone(),
                        source,
                    },
                )?;
                files.push(path);
            }
        }
        Ok(files)
    }
}

/// A camera's depth as RGB8 through the turbo colormap, nearest to farthest valid depth,
/// invalid pixels black.
pub fn depth_panel(c: &CameraFrame) -> Vec<u8> {
    let valid = c.depth_mm.iter().copied().filter(|&d| d != 0);
    let lo = valid.clone().min().unwrap_or(0);
    let hi = valid.max().unwrap_or(1).max(lo + 1);
    depth_colormap(&c.depth_mm, lo, hi)
}

/// Writes the snapshots of `frame` into `out` at [`SNAPSHOT_SIZE`] (see
/// [`Snapshotter::write`]); `geomvla snapshot` and `geomvla demo` call this.
pub fn write_snapshots(frame: &DebugFrame, out: &Path) -> Result<Vec<PathBuf>, Render3dError> {
    Snapshotter::new(SNAPSHOT_SIZE.0, SNAPSHOT_SIZE.1)?.write(frame, out)
}
