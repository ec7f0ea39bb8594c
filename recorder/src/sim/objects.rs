//! Tabletop objects of the paper's real-world tasks and their geometry.
//!
//! Every object frame sits at the object's geometric centre; for round objects (bottles, cups,
//! marker parts) local z is the axis of symmetry, so "upright" means local z ∥ base z.

use nalgebra::{Isometry3, Unit, Vector3};

/// Shape and size of one object (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObjectShape {
    /// A cuboid with these half extents.
    Block { half_extents: [f64; 3] },
    /// A solid cylinder: bottles, marker body, marker cap.
    Cylinder { radius: f64, height: f64 },
    /// An open-top cup: outer radius, height, wall (and bottom) thickness.
    Cup { radius: f64, height: f64, wall: f64 },
}

/// What an object is, for the task logic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectRole {
    Block,
    Bottle,
    Cup,
    MarkerBody,
    MarkerCap,
}

impl ObjectShape {
    /// Half extent of the shape along a unit direction `d` given in the object frame.
    pub fn half_extent_along(&self, d: &Vector3<f64>) -> f64 {
        match *self {
            ObjectShape::Block { half_extents: h } => {
                h[0] * d.x.abs() + h[1] * d.y.abs() + h[2] * d.z.abs()
            }
            ObjectShape::Cylinder { radius, height } | ObjectShape::Cup { radius, height, .. } => {
                let c = d.z.abs().min(1.0);
                radius * (1.0 - c * c).sqrt() + height / 2.0 * c
            }
        }
    }

    /// Half extent along a base-frame direction for an object at `pose` (T_base_obj).
    pub fn half_extent_along_base(
        &self,
        pose: &Isometry3<f64>,
        d_base: &Unit<Vector3<f64>>,
    ) -> f64 {
        self.half_extent_along(&(pose.rotation.inverse() * d_base.into_inner()))
    }

    /// Radius of the smallest vertical cylinder around the object's axis when upright.
    pub fn footprint_radius(&self) -> f64 {
        match *self {
            ObjectShape::Block { half_extents: h } => h[0].hypot(h[1]),
            ObjectShape::Cylinder { radius, .. } | ObjectShape::Cup { radius, .. } => radius,
        }
    }

    /// Whether the shape is round (its orientation settles as "upright" or "lying").
    pub fn is_round(&self) -> bool {
        !matches!(self, ObjectShape::Block { .. })
    }
}

/// Whether the vertical line through base-frame `(x, y)` crosses the object's top
/// (any resting orientation).
pub fn top_face_contains(shape: &ObjectShape, pose: &Isometry3<f64>, x: f64, y: f64) -> bool {
    let local = pose.inverse_transform_point(&nalgebra::Point3::new(x, y, pose.translation.z));
    match *shape {
        ObjectShape::Block { half_extents: h } => {
            local.x.abs() <= h[0] && local.y.abs() <= h[1] && local.z.abs() <= h[2]
        }
        ObjectShape::Cylinder { radius, height } => {
            local.x.hypot(local.y) <= radius && local.z.abs() <= height / 2.0
        }
        // A cup's rim is too thin to stand on.
        ObjectShape::Cup { .. } => false,
    }
}

/// The axis (object z) in the base frame.
pub fn axis_of(pose: &Isometry3<f64>) -> Vector3<f64> {
    pose.rotation * Vector3::z()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extents_of_cylinder_and_block() {
        let c = ObjectShape::Cylinder {
            radius: 0.02,
            height: 0.1,
        };
        assert!((c.half_extent_along(&Vector3::x()) - 0.02).abs() < 1e-12);
        assert!((c.half_extent_along(&Vector3::z()) - 0.05).abs() < 1e-12);
        let b = ObjectShape::Block {
            half_extents: [0.02, 0.03, 0.04],
        };
        let d = Vector3::new(1.0, 1.0, 0.0).normalize();
        assert!((b.half_extent_along(&d) - 0.05 / 2f64.sqrt()).abs() < 1e-12);
    }
}

/// One object of the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct SimObject {
    pub name: String,
    pub role: ObjectRole,
    pub shape: ObjectShape,
    pub color: [u8; 3],
    /// T_base_obj at the object's centre.
    pub pose: Isometry3<f64>,
    pub graspable: bool,
    /// Held by a gripper now.
    pub held: bool,
    /// Resting inside this cup (index into the object list).
    pub inside: Option<usize>,
    /// A cap joined to its marker body: `(body index, T_body_cap)`.
    pub joined_to: Option<(usize, Isometry3<f64>)>,
}

impl SimObject {
    /// A free object at `pose`.
    pub fn new(
        name: &str,
        role: ObjectRole,
        shape: ObjectShape,
        color: [u8; 3],
        pose: Isometry3<f64>,
    ) -> Self {
        Self {
            name: name.to_string(),
            role,
            shape,
            color,
            pose,
            graspable: role != ObjectRole::Cup,
            held: false,
            inside: None,
            joined_to: None,
        }
    }
}
