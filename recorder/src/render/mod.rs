//! CPU rendering of the simulated station's RGB-D cameras: triangle meshes of primitives,
//! a z-buffered rasteriser writing colour, depth (mm) and body id, and a depth colormap.
//!
//! Conventions follow [`crate::camera`]: pixel `(u, v)` integer = pixel centre, depth = the
//! camera-frame z; poses `T_a_b` map points in frame b into frame a; cameras are optical
//! (x right, y down, z forward).

mod clip;
mod colormap;
mod fill;
mod mesh;
mod raster;
mod scene;

pub use colormap::{depth_colormap, turbo};
pub use mesh::{Bounds, Mesh, MeshError};
pub use raster::Rasterizer;
pub use scene::{RenderError, RenderItem, RenderSettings};
