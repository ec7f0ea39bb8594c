//! The paper's real-world tasks: instructions, seeded layouts with distractors, success.

use super::goals::{rank_slots, triangle_targets};
use super::objects::SimObject;
use super::objects::{ObjectRole, ObjectShape, axis_of};
use super::world::SimWorld;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt;
use thiserror::Error;

/// One of the eight real-world tasks of the GeomVLA paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Task {
    InsertMarker,
    StackBlocks,
    PlaceBottles,
    StandBottle,
    TransferMarker,
    UncapMarker,
    RankByColor,
    PlaceInTriangle,
}

/// An unknown task name.
#[derive(Debug, Error)]
#[error("unknown task `{0}`; known tasks: {known}", known = Task::ALL.map(|t| t.name()).join(", "))]
pub struct UnknownTask(pub String);

/// Object sizes (m).
pub const BLOCK_HALF: f64 = 0.02;
pub const BOTTLE: ObjectShape = ObjectShape::Cylinder {
    radius: 0.022,
    height: 0.11,
};
pub const CUP: ObjectShape = ObjectShape::Cup {
    radius: 0.045,
    height: 0.09,
    wall: 0.004,
};
pub const MARKER: ObjectShape = ObjectShape::Cylinder {
    radius: 0.0075,
    height: 0.145,
};
pub const MARKER_BODY: ObjectShape = ObjectShape::Cylinder {
    radius: 0.0075,
    height: 0.11,
};
pub const MARKER_CAP: ObjectShape = ObjectShape::Cylinder {
    radius: 0.0085,
    height: 0.035,
};
/// Offset of a cap's centre from its marker body's centre along the body axis.
pub const CAP_OFFSET: f64 = 0.0625;

/// Named colours (RGB8).
pub const RED: [u8; 3] = [200, 40, 40];
pub const GREEN: [u8; 3] = [40, 170, 70];
pub const BLUE: [u8; 3] = [40, 80, 200];
pub const PINK: [u8; 3] = [235, 110, 180];
const DISTRACTOR_COLORS: [[u8; 3]; 4] = [
    [230, 200, 40],
    [235, 140, 30],
    [130, 70, 170],
    [120, 120, 120],
];
const MARKER_COLOR: [u8; 3] = [30, 30, 30];
const CAP_COLOR: [u8; 3] = [230, 60, 60];

impl Task {
    /// Every task, in the paper's order.
    pub const ALL: [Task; 8] = [
        Task::InsertMarker,
        Task::StackBlocks,
        Task::PlaceBottles,
        Task::StandBottle,
        Task::TransferMarker,
        Task::UncapMarker,
        Task::RankByColor,
        Task::PlaceInTriangle,
    ];

    /// The command-line name, e.g. `stack_blocks`.
    pub fn name(self) -> &'static str {
        match self {
            Task::InsertMarker => "insert_marker",
            Task::StackBlocks => "stack_blocks",
            Task::PlaceBottles => "place_bottles",
            Task::StandBottle => "stand_bottle",
            Task::TransferMarker => "transfer_marker",
            Task::UncapMarker => "uncap_marker",
            Task::RankByColor => "rank_by_color",
            Task::PlaceInTriangle => "place_in_triangle",
        }
    }

    /// Parses a command-line name.
    pub fn from_name(name: &str) -> Result<Task, UnknownTask> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| UnknownTask(name.to_string()))
    }

    /// The language instruction given to the policy (from the paper's task descriptions).
    pub fn instruction(self) -> &'static str {
        match self {
            Task::InsertMarker => "insert the marker into the cup",
            Task::StackBlocks => "stack the red block on the blue block",
            Task::PlaceBottles => {
                "place the green bottle into the green cup, then place the blue bottle into the blue cup"
            }
            Task::StandBottle => "stand the bottle upright",
            Task::TransferMarker => "transfer the marker from one cup to the other",
            Task::UncapMarker => "uncap the marker",
            Task::RankByColor => "rank the bottles by color: pink, green, blue from left to right",
            Task::PlaceInTriangle => "place the bottles in a triangle",
        }
    }

    /// The initial objects for `seed`: task objects at random poses in reach, plus distractors.
    pub fn layout(self, seed: u64) -> Vec<SimObject> {
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed ^ (self as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut placer = Placer::default();
        let mut objs = Vec::new();
        let upright = |xy: [f64; 2], shape: &ObjectShape| pose_at(xy, half_up(shape), 0.0);
        match self {
            Task::InsertMarker => {
                let xy = placer.sample(&mut rng, 0.08);
                objs.push(lying(
                    "marker",
                    ObjectRole::MarkerBody,
                    MARKER,
                    MARKER_COLOR,
                    xy,
                    rng.random_range(-1.2..1.2),
                ));
                let xy = placer.sample(&mut rng, 0.05);
                objs.push(SimObject::new(
                    "cup",
                    ObjectRole::Cup,
                    CUP,
                    BLUE,
                    upright(xy, &CUP),
                ));
            }
            Task::StackBlocks => {
                for (name, color) in [("red block", RED), ("blue block", BLUE)] {
                    let xy = placer.sample(&mut rng, 0.035);
                    let yaw = rng.random_range(-0.6..0.6);
                    objs.push(SimObject::new(
                        name,
                        ObjectRole::Block,
                        block(),
                        color,
                        pose_at(xy, BLOCK_HALF, yaw),
                    ));
                }
            }
            Task::PlaceBottles => {
                for (name, role, shape, color) in [
                    ("green cup", ObjectRole::Cup, CUP, GREEN),
                    ("blue cup", ObjectRole::Cup, CUP, BLUE),
                    ("green bottle", ObjectRole::Bottle, BOTTLE, GREEN),
                    ("blue bottle", ObjectRole::Bottle, BOTTLE, BLUE),
                ] {
                    let xy = placer.sample(&mut rng, shape.footprint_radius());
                    objs.push(SimObject::new(
                        name,
                        role,
                        shape,
                        color,
                        upright(xy, &shape),
                    ));
                }
            }
            Task::StandBottle => {
                let xy = placer.sample(&mut rng, 0.065);
                objs.push(lying(
                    "bottle",
                    ObjectRole::Bottle,
                    BOTTLE,
                    GREEN,
                    xy,
                    rng.random_range(-1.2..1.2),
                ));
            }
            Task::TransferMarker => {
                let a = placer.sample(&mut rng, 0.05);
                let b = placer.sample(&mut rng, 0.05);
                objs.push(SimObject::new(
                    "source cup",
                    ObjectRole::Cup,
                    CUP,
                    BLUE,
                    upright(a, &CUP),
                ));
                objs.push(SimObject::new(
                    "target cup",
                    ObjectRole::Cup,
                    CUP,
                    GREEN,
                    upright(b, &CUP),
                ));
                // Dropped into the source cup, slightly off-centre, so it settles inside.
                let off = [
                    a[0] + rng.random_range(-0.01..0.01),
                    a[1] + rng.random_range(-0.01..0.01),
                ];
                objs.push(SimObject::new(
                    "marker",
                    ObjectRole::MarkerBody,
                    MARKER,
                    MARKER_COLOR,
                    pose_at(off, 0.2, 0.0),
                ));
            }
            Task::UncapMarker => {
                let xy = placer.sample(&mut rng, 0.08);
                let yaw = rng.random_range(-1.2..1.2);
                let body = lying(
                    "marker",
                    ObjectRole::MarkerBody,
                    MARKER_BODY,
                    MARKER_COLOR,
                    xy,
                    yaw,
                );
                let mut cap = SimObject::new(
                    "cap",
                    ObjectRole::MarkerCap,
                    MARKER_CAP,
                    CAP_COLOR,
                    body.pose,
                );
                cap.joined_to = Some((objs.len(), Isometry3::translation(0.0, 0.0, CAP_OFFSET)));
                objs.push(body);
                objs.push(cap);
            }
            Task::RankByColor | Task::PlaceInTriangle => {
                let mut colors = [
                    ("pink bottle", PINK),
                    ("green bottle", GREEN),
                    ("blue bottle", BLUE),
                ];
                // A row along y, in random order.
                for i in (1..3).rev() {
                    colors.swap(i, rng.random_range(0..=i));
                }
                // Ranking starts from an unranked row (the ranked order puts pink at +y).
                if self == Task::RankByColor
                    && colors[2].0 == "pink bottle"
                    && colors[0].0 == "blue bottle"
                {
                    colors.swap(0, 2);
                }
                let x = rng.random_range(0.27..0.33);
                for (k, (name, color)) in colors.iter().enumerate() {
                    let xy = [
                        x + rng.random_range(-0.01..0.01),
                        (k as f64 - 1.0) * 0.11 + rng.random_range(-0.01..0.01),
                    ];
                    placer.taken.push((xy, 0.03));
                    objs.push(SimObject::new(
                        name,
                        ObjectRole::Bottle,
                        BOTTLE,
                        *color,
                        upright(xy, &BOTTLE),
                    ));
                }
                // Keep the goal slots free of distractors.
                let goals: Vec<[f64; 2]> = if self == Task::RankByColor {
                    rank_slots().iter().map(|(_, xy)| *xy).collect()
                } else {
                    triangle_targets([x, 0.0]).to_vec()
                };
                placer.taken.extend(goals.into_iter().map(|g| (g, 0.04)));
            }
        }
        // One or two distractors that the task does not involve.
        let distractors = if matches!(self, Task::RankByColor | Task::PlaceInTriangle) {
            1
        } else {
            rng.random_range(1..=2)
        };
        for d in 0..distractors {
            let color = DISTRACTOR_COLORS[rng.random_range(0..DISTRACTOR_COLORS.len())];
            let cylinder = rng.random_bool(0.5);
            let shape = if cylinder {
                ObjectShape::Cylinder {
                    radius: 0.02,
                    height: 0.07,
                }
            } else {
                block()
            };
            let xy =
                placer.sample_region(&mut rng, shape.footprint_radius(), [0.2, 0.5], [-0.3, 0.3]);
            let role = if cylinder {
                ObjectRole::Bottle
            } else {
                ObjectRole::Block
            };
            let mut o = SimObject::new(
                &format!("distractor {d}"),
                role,
                shape,
                color,
                upright(xy, &shape),
            );
            o.pose.rotation =
                UnitQuaternion::from_euler_angles(0.0, 0.0, rng.random_range(-1.5..1.5));
            objs.push(o);
        }
        objs
    }

    /// Whether the world shows the task done (no object held).
    pub fn success(self, world: &SimWorld) -> bool {
        let o = &world.objects;
        let find = |name: &str| o.iter().position(|x| x.name == name);
        if o.iter().any(|x| x.held) {
            return false;
        }
        let upright_on_table = |i: usize| {
            is_upright(&o[i])
                && o[i].inside.is_none()
                && (o[i].pose.translation.z - half_up(&o[i].shape)).abs() < 0.003
        };
        match self {
            Task::InsertMarker => {
                let (m, c) = (find("marker"), find("cup"));
                matches!((m, c), (Some(m), Some(c)) if o[m].inside == Some(c) && is_upright(&o[m]))
            }
            Task::StackBlocks => {
                let (Some(a), Some(b)) = (find("red block"), find("blue block")) else {
                    return false;
                };
                let d = o[a].pose.translation.vector - o[b].pose.translation.vector;
                d.xy().norm() < BLOCK_HALF && (d.z - 2.0 * BLOCK_HALF).abs() < 0.003
            }
            Task::PlaceBottles => {
                let pairs = [("green bottle", "green cup"), ("blue bottle", "blue cup")];
                pairs.iter().all(|(b, c)| match (find(b), find(c)) {
                    (Some(b), Some(c)) => o[b].inside == Some(c),
                    _ => false,
                })
            }
            Task::StandBottle => find("bottle").is_some_and(upright_on_table),
            Task::TransferMarker => match (find("marker"), find("target cup")) {
                (Some(m), Some(c)) => o[m].inside == Some(c) && is_upright(&o[m]),
                _ => false,
            },
            Task::UncapMarker => match (find("marker"), find("cap")) {
                (Some(m), Some(c)) => {
                    o[c].joined_to.is_none()
                        && (o[c].pose.translation.vector - o[m].pose.translation.vector).norm()
                            > CAP_OFFSET + 0.02
                }
                _ => false,
            },
            Task::RankByColor => {
                let ids: Option<Vec<usize>> = ["pink bottle", "green bottle", "blue bottle"]
                    .iter()
                    .map(|n| find(n))
                    .collect();
                let Some(ids) = ids else { return false };
                let ys: Vec<f64> = ids.iter().map(|&i| o[i].pose.translation.y).collect();
                ids.iter().all(|&i| upright_on_table(i))
                    && ys[0] - ys[1] > 0.05
                    && ys[1] - ys[2] > 0.05
            }
            Task::PlaceInTriangle => {
                let ids: Vec<usize> = o
                    .iter()
                    .enumerate()
                    .filter(|(_, x)| x.name.ends_with("bottle"))
                    .map(|(i, _)| i)
                    .collect();
                if ids.len() != 3 || !ids.iter().all(|&i| upright_on_table(i)) {
                    return false;
                }
                let p: Vec<Vector3<f64>> =
                    ids.iter().map(|&i| o[i].pose.translation.vector).collect();
                let sides = [
                    (p[0] - p[1]).xy().norm(),
                    (p[1] - p[2]).xy().norm(),
                    (p[2] - p[0]).xy().norm(),
                ];
                let area2 = ((p[1] - p[0]).xy().perp(&(p[2] - p[0]).xy())).abs();
                let longest = sides.iter().cloned().fold(0.0, f64::max);
                sides.iter().all(|&s| s > 0.07) && area2 / longest > 0.05
            }
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

fn block() -> ObjectShape {
    ObjectShape::Block {
        half_extents: [BLOCK_HALF; 3],
    }
}

/// Half height of a shape standing upright.
fn half_up(shape: &ObjectShape) -> f64 {
    shape.half_extent_along(&Vector3::z())
}

fn is_upright(o: &SimObject) -> bool {
    axis_of(&o.pose).z.abs() > 0.99
}

fn pose_at(xy: [f64; 2], z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xy[0], xy[1], z),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}

/// A round object lying on the table with its axis at heading `yaw`.
fn lying(
    name: &str,
    role: ObjectRole,
    shape: ObjectShape,
    color: [u8; 3],
    xy: [f64; 2],
    yaw: f64,
) -> SimObject {
    let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
        * UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0);
    let r = shape.half_extent_along(&Vector3::x());
    SimObject::new(
        name,
        role,
        shape,
        color,
        Isometry3::from_parts(Translation3::new(xy[0], xy[1], r), rot),
    )
}

/// Rejection sampling of non-overlapping footprints in the arm's comfortable reach.
#[derive(Default)]
struct Placer {
    taken: Vec<([f64; 2], f64)>,
}

impl Placer {
    fn sample(&mut self, rng: &mut ChaCha8Rng, radius: f64) -> [f64; 2] {
        self.sample_region(rng, radius, [0.26, 0.44], [-0.18, 0.18])
    }

    fn sample_region(
        &mut self,
        rng: &mut ChaCha8Rng,
        radius: f64,
        xs: [f64; 2],
        ys: [f64; 2],
    ) -> [f64; 2] {
        let mut best = ([xs[0], ys[0]], f64::NEG_INFINITY);
        for _ in 0..400 {
            let p = [
                rng.random_range(xs[0]..xs[1]),
                rng.random_range(ys[0]..ys[1]),
            ];
            let clearance = self
                .taken
                .iter()
                .map(|(q, r)| (p[0] - q[0]).hypot(p[1] - q[1]) - r - radius)
                .fold(f64::INFINITY, f64::min);
            if clearance > 0.035 {
                best = (p, clearance);
                break;
            }
            if clearance > best.1 {
                best = (p, clearance);
            }
        }
        self.taken.push((best.0, radius));
        best.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_known_ones() {
        for t in Task::ALL {
            assert_eq!(Task::from_name(t.name()).unwrap(), t);
        }
        let err = Task::from_name("stack").unwrap_err().to_string();
        assert!(
            err.starts_with("unknown task `stack`; known tasks: insert_marker, stack_blocks"),
            "{err}"
        );
    }
}
