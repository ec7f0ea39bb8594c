//! The station's simulated RGB-D cameras: meshes for the table, the follower links and the
//! objects, rendered with the CPU rasterizer from each camera's current pose.

use super::objects::ObjectShape;
use super::world::{ARM_BODY_BASE, OBJECT_BODY_BASE, SimWorld, TABLE_BODY_ID};
use crate::sim::raster::{Mesh, MeshError, Rasterizer, RenderError, RenderItem, RenderSettings};
use crate::station::frame::RgbdFrame;
use crate::station::kinematics::Shape;
use crate::station::{StationConfig, TableConfig};
use nalgebra::{Isometry3, Vector3};
use thiserror::Error;

/// Facets around round meshes.
const SEGMENTS: u32 = 32;

/// Errors of the simulated cameras.
#[derive(Debug, Error)]
pub enum SimCameraError {
    #[error("mesh for {what}: {source}")]
    Mesh { what: String, source: MeshError },
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// One visual part of a body: its mesh, where it sits on the body, its colour.
pub(crate) struct Part {
    pub(crate) mesh: Mesh,
    /// T_body_mesh.
    pub(crate) offset: Isometry3<f64>,
    pub(crate) color: [u8; 3],
}

/// The table top's slab (its body frame at the slab's centre, [`TableConfig::t_base_table`]).
pub(crate) fn table_part(t: &TableConfig) -> Result<Part, SimCameraError> {
    Ok(Part {
        mesh: mesh_or(
            "table",
            Mesh::cuboid(Vector3::new(
                t.size[0] / 2.0,
                t.size[1] / 2.0,
                t.thickness / 2.0,
            )),
        )?,
        offset: Isometry3::identity(),
        color: t.color,
    })
}

/// The visual parts of every follower link of `station`: `[arm][link][part]`, from the URDF
/// primitives (boxes, cylinders, spheres).
pub(crate) fn follower_link_parts(
    station: &StationConfig,
) -> Result<Vec<Vec<Vec<Part>>>, SimCameraError> {
    let mut links = Vec::new();
    for arm in &station.arms {
        let mut per_link = Vec::new();
        for link in &arm.follower.links {
            let mut parts = Vec::new();
            for v in &link.visuals {
                let what = format!("{}/{}", arm.name, link.name);
                let mesh = match v.shape {
                    Shape::Box { half_extents } => Mesh::cuboid(half_extents),
                    Shape::Cylinder { radius, length } => Mesh::cylinder(radius, length / 2.0, 24),
                    Shape::Sphere { radius } => Mesh::sphere(radius, 16),
                };
                parts.push(Part {
                    mesh: mesh_or(&what, mesh)?,
                    offset: v.origin,
                    color: v.color,
                });
            }
            per_link.push(parts);
        }
        links.push(per_link);
    }
    Ok(links)
}

/// Renders every camera of a simulated station.
pub struct StationCameras {
    rasterizer: Rasterizer,
    meshes: StationMeshes,
}

/// Meshes of the table, each follower link and each object.
struct StationMeshes {
    table: Part,
    /// Per arm, per link: the link's visual parts.
    links: Vec<Vec<Vec<Part>>>,
    /// Per object: its part.
    objects: Vec<Part>,
}

fn mesh_or(what: &str, m: Result<Mesh, MeshError>) -> Result<Mesh, SimCameraError> {
    m.map_err(|source| SimCameraError::Mesh {
        what: what.to_string(),
        source,
    })
}

fn object_part(name: &str, shape: &ObjectShape, color: [u8; 3]) -> Result<Part, SimCameraError> {
    let (mesh, offset) = match *shape {
        ObjectShape::Block { half_extents: h } => {
            (Mesh::cuboid(Vector3::from(h)), Isometry3::identity())
        }
        ObjectShape::Cylinder { radius, height } => (
            Mesh::cylinder(radius, height / 2.0, SEGMENTS),
            Isometry3::identity(),
        ),
        // The cup mesh starts at its bottom; object frames sit at the centre.
        ObjectShape::Cup {
            radius,
            height,
            wall,
        } => (
            Mesh::cup(radius, height, wall, SEGMENTS),
            Isometry3::translation(0.0, 0.0, -height / 2.0),
        ),
    };
    Ok(Part {
        mesh: mesh_or(name, mesh)?,
        offset,
        color,
    })
}

impl StationCameras {
    /// Meshes for everything in `world` (its object list is fixed for the episode).
    pub fn new(world: &SimWorld) -> Result<Self, SimCameraError> {
        let table = table_part(&world.station.table)?;
        let links = follower_link_parts(&world.station)?;
        let objects = world
            .objects
            .iter()
            .map(|o| object_part(&o.name, &o.shape, o.color))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            rasterizer: Rasterizer::new(RenderSettings::default())?,
            meshes: StationMeshes {
                table,
                links,
                objects,
            },
        })
    }
}

impl StationMeshes {
    fn items<'a>(&'a self, world: &SimWorld) -> Vec<RenderItem<'a>> {
        let mut items = Vec::new();
        for body in world.body_poses() {
            let parts: &[Part] = if body.id == TABLE_BODY_ID {
                std::slice::from_ref(&self.table)
            } else if body.id >= OBJECT_BODY_BASE {
                std::slice::from_ref(&self.objects[(body.id - OBJECT_BODY_BASE) as usize])
            } else {
                let k = body.id - ARM_BODY_BASE;
                &self.links[(k / 64) as usize][(k % 64) as usize]
            };
            items.extend(parts.iter().map(|p| RenderItem {
                mesh: &p.mesh,
                t_base_body: body.pose * p.offset,
                color: p.color,
                body_id: body.id,
            }));
        }
        items
    }
}

impl StationCameras {
    /// Renders camera `camera` (index into the station's cameras) as the world is now.
    pub fn render(&mut self, world: &SimWorld, camera: usize) -> Result<RgbdFrame, SimCameraError> {
        let mut frame = RgbdFrame::default();
        self.render_into(world, camera, &mut frame)?;
        Ok(frame)
    }

    /// Like [`Self::render`], reusing `frame`'s buffers.
    pub fn render_into(
        &mut self,
        world: &SimWorld,
        camera: usize,
        frame: &mut RgbdFrame,
    ) -> Result<(), SimCameraError> {
        let cam = &world.station.cameras[camera];
        let t_base_cam = world.camera_pose(camera);
        let items = self.meshes.items(world);
        self.rasterizer.render_into(
            &items,
            &cam.intrinsics,
            &t_base_cam,
            &cam.name,
            world.time_ns,
            frame,
        )?;
        Ok(())
    }

    /// Renders every camera.
    pub fn render_all(&mut self, world: &SimWorld) -> Result<Vec<RgbdFrame>, SimCameraError> {
        (0..world.station.cameras.len())
            .map(|c| self.render(world, c))
            .collect()
    }
}
