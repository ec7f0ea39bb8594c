//! CPU rendering of the simulated station's RGB-D cameras: triangle meshes of primitives,
//! a z-buffered rasteriser writing colour, depth (mm) and body id, and a depth colormap.
//!
//! Conventions follow [`crate::station::pinhole`]: pixel `(u, v)` integer = pixel centre, depth = the
//! camera-frame z; poses `T_a_b` map points in frame b into frame a; cameras are optical
//! (x right, y down, z forward).
//!
//! ```
//! use geomvla_recorder::station::pinhole::CameraIntrinsics;
//! use geomvla_recorder::sim::raster::{Mesh, Rasterizer, RenderItem};
//! use nalgebra::{Isometry3, Vector3};
//!
//! let cup = Mesh::cup(0.04, 0.1, 0.004, 32).unwrap();
//! let k = CameraIntrinsics {
//!     fx: 460.0, fy: 460.0, cx: 319.5, cy: 239.5, width: 640, height: 480,
//!     depth_min: 0.1, depth_max: 3.0,
//! };
//! // Camera 0.5 m in front of the cup (base z up), looking along base +y.
//! let t_base_cam = Isometry3::new(
//!     Vector3::new(0.0, -0.5, 0.05),
//!     Vector3::new(-std::f64::consts::FRAC_PI_2, 0.0, 0.0),
//! );
//! let items = [RenderItem {
//!     mesh: &cup,
//!     t_base_body: Isometry3::identity(),
//!     color: [220, 60, 60],
//!     body_id: 1,
//! }];
//! let mut raster = Rasterizer::default();
//! let frame = raster.render(&items, &k, &t_base_cam, "front", 0).unwrap();
//! let centre = (240 * 640 + 320) as usize;
//! assert_eq!(frame.body_id[centre], 1);
//! assert_eq!(frame.depth_mm[centre], 460); // 0.5 m minus the 4 cm radius
//! ```

mod clip;
mod colormap;
mod fill;
mod items;
mod mesh;
mod rasterizer;

pub use colormap::{depth_colormap, turbo};
pub use items::{RenderError, RenderItem, RenderSettings};
pub use mesh::{Bounds, Mesh, MeshError};
pub use rasterizer::Rasterizer;
