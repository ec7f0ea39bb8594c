//! Where a released object comes to rest: upright or lying, inside a container when aligned
//! over it, else on the highest surface below its centre (table, another object, the floor).

use super::objects::{ObjectRole, ObjectShape, SimObject, axis_of, top_face_contains};
use crate::station::TableConfig;
use nalgebra::{Translation3, Unit, UnitQuaternion, Vector3};

/// Round objects within this angle of vertical stand upright; others lie down.
const UPRIGHT_TOLERANCE_RAD: f64 = 0.5;
/// Objects funnel into a cup when they overlap its opening by this much.
const CONTAINER_FUNNEL_M: f64 = 0.012;
/// Height of the floor below the table top.
pub const FLOOR_Z: f64 = -0.75;

/// Rotates the object so that it rests: round shapes upright or lying, blocks face down.
fn settle_orientation(obj: &mut SimObject) {
    let up = Vector3::z();
    let (from, to) = match obj.shape {
        ObjectShape::Block { .. } => {
            let r = obj.pose.rotation;
            let axes = [r * Vector3::x(), r * Vector3::y(), r * Vector3::z()];
            let best = axes
                .iter()
                .max_by(|a, b| a.z.abs().total_cmp(&b.z.abs()))
                .copied()
                .unwrap_or(up);
            (best, up * best.z.signum())
        }
        _ => {
            let a = axis_of(&obj.pose);
            if a.z.abs() > UPRIGHT_TOLERANCE_RAD.cos() || force_upright(obj) {
                (a, up * if a.z < 0.0 { -1.0 } else { 1.0 })
            } else {
                let h = Vector3::new(a.x, a.y, 0.0);
                let h = if h.norm() < 1e-9 {
                    Vector3::x()
                } else {
                    h.normalize()
                };
                (a, h)
            }
        }
    };
    if let Some(rot) = UnitQuaternion::rotation_between(&from, &to) {
        obj.pose.rotation = rot * obj.pose.rotation;
    }
}

fn force_upright(obj: &SimObject) -> bool {
    obj.inside.is_some()
}

fn half_height(obj: &SimObject) -> f64 {
    obj.shape
        .half_extent_along_base(&obj.pose, &Unit::new_unchecked(Vector3::z()))
}

/// Settles object `idx` (not held) among the others on `table`.
pub fn settle(objects: &mut [SimObject], idx: usize, table: &TableConfig) {
    objects[idx].inside = None;
    settle_orientation(&mut objects[idx]);
    let (x, y) = (
        objects[idx].pose.translation.x,
        objects[idx].pose.translation.y,
    );
    let bottom = objects[idx].pose.translation.z - half_height(&objects[idx]);
    let radial = objects[idx]
        .shape
        .half_extent_along_base(&objects[idx].pose, &Unit::new_unchecked(Vector3::x()))
        .max(
            objects[idx]
                .shape
                .half_extent_along_base(&objects[idx].pose, &Unit::new_unchecked(Vector3::y())),
        );
    // A container below, aligned with the object?
    for c in 0..objects.len() {
        if c == idx || objects[c].role != ObjectRole::Cup || objects[c].held {
            continue;
        }
        let ObjectShape::Cup {
            radius,
            height,
            wall,
        } = objects[c].shape
        else {
            continue;
        };
        if axis_of(&objects[c].pose).z < 0.95 {
            continue;
        }
        let inner = radius - wall;
        let centre = objects[c].pose.translation.vector;
        let d = (x - centre.x).hypot(y - centre.y);
        let cup_bottom = centre.z - height / 2.0 + wall;
        if radial < inner
            && d + radial <= inner + CONTAINER_FUNNEL_M
            && bottom >= cup_bottom - 0.005
        {
            let obj = &mut objects[idx];
            obj.inside = Some(c);
            settle_orientation(obj);
            let pull = if d + radial > inner && d > 1e-9 {
                (d + radial - inner) / d
            } else {
                0.0
            };
            let nx = x + (centre.x - x) * pull;
            let ny = y + (centre.y - y) * pull;
            let hz = half_height(obj);
            obj.pose.translation = Translation3::new(nx, ny, cup_bottom + hz);
            return;
        }
    }
    // The highest surface under the centre that is not above the object's bottom.
    let on_table = (x - table.center[0]).abs() <= table.size[0] / 2.0
        && (y - table.center[1]).abs() <= table.size[1] / 2.0;
    let mut support = if on_table { 0.0 } else { FLOOR_Z };
    for (j, other) in objects.iter().enumerate() {
        if j == idx || other.held || other.inside.is_some() {
            continue;
        }
        let top = other.pose.translation.z + half_height(other);
        if top <= bottom + 0.01
            && top > support
            && top_face_contains(&other.shape, &other.pose, x, y)
        {
            support = top;
        }
    }
    let hz = half_height(&objects[idx]);
    objects[idx].pose.translation.z = support + hz;
}
