//! Triangle meshes of the simulated station's primitives (boxes, cylinders, cups, spheres,
//! capsules), in the body frame, with flat per-face normals and bounds for culling.
//!
//! Winding convention: every triangle is counter-clockwise seen from outside, so its outward
//! normal is `(b - a) × (c - a)`. All round primitives are surfaces of revolution about the
//! body z axis, built from a profile polygon; their vertices lie *on* the true surface
//! (inscribed polygons), so flat facets are at most `r (1 - cos(π / segments))` inside it.

use nalgebra::{Point3, Vector3};
use thiserror::Error;

/// Why a mesh could not be built.
#[derive(Debug, Error, PartialEq)]
pub enum MeshError {
    /// A dimension is zero, negative or not finite.
    #[error("mesh {shape}: {name} = {value} must be finite and > 0")]
    BadDimension {
        shape: &'static str,
        name: &'static str,
        value: f64,
    },
    /// Too few segments around the axis (or rings) to make a solid.
    #[error("mesh {shape}: {name} = {value} must be at least {min}")]
    TooFewSegments {
        shape: &'static str,
        name: &'static str,
        value: u32,
        min: u32,
    },
    /// The cup wall leaves no cavity or no floor.
    #[error(
        "mesh cup: wall {wall} must be smaller than outer_radius {outer_radius} and height {height}"
    )]
    CupWallTooThick {
        wall: f64,
        outer_radius: f64,
        height: f64,
    },
    /// A triangle refers to a vertex that does not exist.
    #[error("mesh: triangle {triangle} uses vertex {index}, but there are only {count} vertices")]
    BadIndex {
        triangle: usize,
        index: u32,
        count: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("mesh: vertex {index} is not finite")]
    NonFiniteVertex { index: usize },
    /// The mesh has no triangles.
    #[error("mesh: no triangles")]
    Empty,
}

/// Axis-aligned box and bounding sphere of a mesh, in the body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Smallest corner of the axis-aligned bounding box.
    pub min: Point3<f64>,
    /// Largest corner of the axis-aligned bounding box.
    pub max: Point3<f64>,
    /// Centre of the bounding sphere (the box centre).
    pub center: Point3<f64>,
    /// Radius of the bounding sphere: it contains every vertex.
    pub radius: f64,
}

/// A triangle mesh in its body frame: positions, counter-clockwise triangles (seen from
/// outside) and one unit normal per triangle for flat shading.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    positions: Vec<Point3<f64>>,
    triangles: Vec<[u32; 3]>,
    normals: Vec<Vector3<f64>>,
    two_sided: bool,
    bounds: Bounds,
}

impl Mesh {
    /// Builds a mesh from positions and counter-clockwise triangles; face normals come from
    /// the winding. Degenerate (zero-area) triangles are kept with a zero normal and are never
    /// drawn. The mesh is one-sided (back faces culled); see [`Mesh::with_two_sided`].
    pub fn new(positions: Vec<Point3<f64>>, triangles: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        if triangles.is_empty() {
            return Err(MeshError::Empty);
        }
        if let Some(index) = positions
            .iter()
            .position(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFiniteVertex { index });
        }
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= positions.len()) {
                return Err(MeshError::BadIndex {
                    triangle: t,
                    index,
                    count: positions.len(),
                });
            }
        }
        let normals = triangles
            .iter()
            .map(|&[a, b, c]| {
                let (a, b, c) = (
                    positions[a as usize],
                    positions[b as usize],
                    positions[c as usize],
                );
                let n = (b - a).cross(&(c - a));
                let len = n.norm();
                if len > 0.0 { n / len } else { Vector3::zeros() }
            })
            .collect();
        let mut min = positions[triangles[0][0] as usize];
        let mut max = min;
        for p in triangles.iter().flatten().map(|&i| &positions[i as usize]) {
            min = min.inf(p);
            max = max.sup(p);
        }
        let center = nalgebra::center(&min, &max);
        let radius = triangles
            .iter()
            .flatten()
            .map(|&i| (positions[i as usize] - center).norm())
            .fold(0.0, f64::max);
        Ok(Self {
            positions,
            triangles,
            normals,
            two_sided: false,
            bounds: Bounds {
                min,
                max,
                center,
                radius,
            },
        })
    }

    /// Marks the mesh two-sided: back faces are drawn too (shaded with the flipped normal).
    /// Use it for open surfaces such as a single quad; the closed primitives do not need it.
    pub fn with_two_sided(mut self, two_sided: bool) -> Self {
        self.two_sided = two_sided;
        self
    }

    /// A box centred on the body origin with the given half extents along x, y, z (12
    /// triangles).
    pub fn cuboid(half_extents: Vector3<f64>) -> Result<Self, MeshError> {
        for (name, value) in ["half_x", "half_y", "half_z"]
            .into_iter()
            .zip(half_extents.iter())
        {
            check_dim("cuboid", name, *value)?;
        }
        let h = half_extents;
        let positions = (0..8)
            .map(|i| {
                Point3::new(
                    if i & 1 == 0 { -h.x } else { h.x },
                    if i & 2 == 0 { -h.y } else { h.y },
                    if i & 4 == 0 { -h.z } else { h.z },
                )
            })
            .collect();
        // Corner i has bit 0 = +x, bit 1 = +y, bit 2 = +z; each face as a CCW quad from outside.
        let quads = [
            [0, 2, 3, 1], // -z
            [4, 5, 7, 6], // +z
            [0, 1, 5, 4], // -y
            [2, 6, 7, 3], // +y
            [0, 4, 6, 2], // -x
            [1, 3, 7, 5], // +x
        ];
        let triangles = quads
            .iter()
            .flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]])
            .collect();
        Self::new(positions, triangles)
    }

    /// A capped cylinder about the body z axis, centred on the origin, spanning
    /// `z ∈ [-half_length, half_length]`, with `segments` facets around (≥ 3).
    pub fn cylinder(radius: f64, half_length: f64, segments: u32) -> Result<Self, MeshError> {
        check_dim("cylinder", "radius", radius)?;
        check_dim("cylinder", "half_length", half_length)?;
        check_segments("cylinder", "segments", segments, 3)?;
        let (r, h) = (radius, half_length);
        revolve(&[(0.0, -h), (r, -h), (r, h), (0.0, h)], segments)
    }

    /// A cup (open top, walls and floor `wall` thick) about the body z axis. The origin is the
    /// centre of the outside of the bottom: the cup spans `z ∈ [0, height]`, the cavity
    /// `r < outer_radius - wall`, `z ∈ [wall, height]`. A closed solid, so back-face culling
    /// applies and the inside of the cup is visible through the opening.
    pub fn cup(
        outer_radius: f64,
        height: f64,
        wall: f64,
        segments: u32,
    ) -> Result<Self, MeshError> {
        check_dim("cup", "outer_radius", outer_radius)?;
        check_dim("cup", "height", height)?;
        check_dim("cup", "wall", wall)?;
        check_segments("cup", "segments", segments, 3)?;
        if wall >= outer_radius || wall >= height {
            return Err(MeshError::CupWallTooThick {
                wall,
                outer_radius,
                height,
            });
        }
        let (ro, ri, h) = (outer_radius, outer_radius - wall, height);
        revolve(
            &[
                (0.0, 0.0),
                (ro, 0.0),
                (ro, h),
                (ri, h),
                (ri, wall),
                (0.0, wall),
            ],
            segments,
        )
    }

    /// A sphere centred on the origin: `segments` facets around the z axis (≥ 3) and
    /// `segments / 2` (at least 2) bands from pole to pole.
    pub fn sphere(radius: f64, segments: u32) -> Result<Self, MeshError> {
        check_dim("sphere", "radius", radius)?;
        check_segments("sphere", "segments", segments, 3)?;
        let rings = (segments / 2).max(2);
        let profile: Vec<(f64, f64)> = (0..=rings)
            .map(|i| {
                let a = std::f64::consts::PI * i as f64 / rings as f64;
                // Poles exactly on the axis (sin π is not exactly 0), so the mesh is closed.
                let r = if i == 0 || i == rings {
                    0.0
                } else {
                    radius * a.sin()
                };
                (r, -radius * a.cos())
            })
            .collect();
        revolve(&profile, segments)
    }

    /// A capsule about the body z axis centred on the origin: a cylinder of `radius` spanning
    /// `z ∈ [-half_length, half_length]` closed by two hemispheres; `segments` facets around.
    pub fn capsule(radius: f64, half_length: f64, segments: u32) -> Result<Self, MeshError> {
        check_dim("capsule", "radius", radius)?;
        check_dim("capsule", "half_length", half_length)?;
        check_segments("capsule", "segments", segments, 3)?;
        let quarter = (segments / 4).max(1);
        let mut profile = Vec::new();
        for i in 0..=quarter {
            let a = std::f64::consts::FRAC_PI_2 * i as f64 / quarter as f64;
            profile.push((radius * a.sin(), -half_length - radius * a.cos()));
        }
        for i in 0..=quarter {
            let a = std::f64::consts::FRAC_PI_2 * i as f64 / quarter as f64;
            let r = if i == quarter { 0.0 } else { radius * a.cos() };
            profile.push((r, half_length + radius * a.sin()));
        }
        revolve(&profile, segments)
    }

    /// Vertex positions in the body frame (metres).
    pub fn positions(&self) -> &[Point3<f64>] {
        &self.positions
    }

    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Unit outward normal of each triangle (zero for degenerate triangles).
    pub fn face_normals(&self) -> &[Vector3<f64>] {
        &self.normals
    }

    /// Whether back faces are drawn.
    pub fn two_sided(&self) -> bool {
        self.two_sided
    }

    /// Bounding box and sphere in the body frame.
    pub fn bounds(&self) -> &Bounds {
        &self.bounds
    }
}

fn check_dim(shape: &'static str, name: &'static str, value: f64) -> Result<(), MeshError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(MeshError::BadDimension { shape, name, value })
    }
}

fn check_segments(
    shape: &'static str,
    name: &'static str,
    value: u32,
    min: u32,
) -> Result<(), MeshError> {
    if value >= min {
        Ok(())
    } else {
        Err(MeshError::TooFewSegments {
            shape,
            name,
            value,
            min,
        })
    }
}

/// Surface of revolution about z from a profile of `(r, z)` points traversed with the solid on
/// its left (e.g. bottom centre → rim → top centre). Points with `r == 0` are single vertices on
/// the axis; consecutive points make a band of quads (or a fan next to the axis).
fn revolve(profile: &[(f64, f64)], segments: u32) -> Result<Mesh, MeshError> {
    let n = segments as usize;
    let mut positions = Vec::new();
    // First vertex index of each profile point's ring (a ring of 1 on the axis).
    let mut ring_start = Vec::with_capacity(profile.len());
    for &(r, z) in profile {
        ring_start.push(positions.len() as u32);
        if r == 0.0 {
            positions.push(Point3::new(0.0, 0.0, z));
        } else {
            for j in 0..n {
                let a = std::f64::consts::TAU * j as f64 / n as f64;
                positions.push(Point3::new(r * a.cos(), r * a.sin(), z));
            }
        }
    }
    let vertex = |p: usize, j: usize| -> u32 {
        if profile[p].0 == 0.0 {
            ring_start[p]
        } else {
            ring_start[p] + (j % n) as u32
        }
    };
    let mut triangles = Vec::new();
    for p in 0..profile.len() - 1 {
        let (a_axis, b_axis) = (profile[p].0 == 0.0, profile[p + 1].0 == 0.0);
        if a_axis && b_axis {
            continue;
        }
        for j in 0..n {
            let (a0, a1) = (vertex(p, j), vertex(p, j + 1));
            let (b0, b1) = (vertex(p + 1, j), vertex(p + 1, j + 1));
            if !b_axis {
                triangles.push([a0, b1, b0]);
            }
            if !a_axis {
                triangles.push([a0, a1, b1]);
            }
        }
    }
    Mesh::new(positions, triangles)
}
