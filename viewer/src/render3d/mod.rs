//! The 3D view of the debugger on wgpu: [`Scene3d`] primitives built from a
//! [`crate::debug_frame::DebugFrame`], drawn offscreen for snapshots ([`OffscreenRenderer`],
//! [`snapshot`]) and inside egui for the GUI ([`egui_view`]).

pub mod anchor_pick;
pub mod camera;
pub mod egui_view;
pub mod fixture;
pub mod gpu;
pub mod offscreen;
pub mod renderer;
pub mod scene;
pub mod sim_frame;
pub mod snapshot;
pub mod target;

pub use camera::{OrbitCamera, VirtualCamera, snapshot_cameras};
pub use gpu::Gpu;
pub use offscreen::OffscreenRenderer;
pub use scene::{Layers, Scene3d};
pub use snapshot::{Snapshotter, write_snapshots};

use std::path::PathBuf;

/// What can go wrong while rendering.
#[derive(Debug, thiserror::Error)]
pub enum Render3dError {
    #[error(
        "no wgpu adapter: neither a GPU nor a software fallback (Mesa's lavapipe, package \
         mesa-vulkan-drivers) was found: {0}"
    )]
    NoAdapter(String),
    #[error("creating the wgpu device on {0}")]
    Device(String),
    #[error("reading the rendered image back from the GPU: {0}")]
    Readback(String),
    #[error("waiting for the GPU to finish drawing: {0}")]
    Wait(String),
    #[error("simulated station: {0}")]
    Sim(String),
    #[error("creating {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: image::ImageError,
    },
}
