//! Scripted experts: per task, a sequence of pick/place stages expanded into tool-pose
//! waypoints from the world as it is when each stage starts, followed with IK every tick.
//! The expert plays a *virtual leader arm*: its output is leader joint targets (six arm joints
//! and the leader gripper angle) that the teleop mapping turns into follower commands.

use super::goals::{rank_slots, triangle_targets};
use super::objects::{ObjectRole, axis_of};
use super::tasks::{BOTTLE, Task};
use super::world::SimWorld;
use crate::station::arm::{ARM_JOINTS, JOINTS, START_POSE};
use crate::station::kinematics::IkOptions;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use std::collections::VecDeque;
use std::f64::consts::{FRAC_PI_2, PI};

/// Tool speed limits of the expert's motions.
const LINEAR_SPEED: f64 = 0.25;
const ANGULAR_SPEED: f64 = 1.2;
const MIN_MOVE_S: f64 = 0.4;
const GRIP_S: f64 = 0.5;
/// Tracking accuracy the expert accepts from IK near singular wrist poses.
const IK_ACCEPT_POSITION_M: f64 = 0.002;
const IK_ACCEPT_ROTATION_RAD: f64 = 0.02;
/// Lowest tool height above the table for top-down grasps (fingertips clear the table).
const MIN_TCP_Z: f64 = 0.026;

/// One high-level step of a plan.
#[derive(Clone, Debug, PartialEq)]
enum Stage {
    /// Approach, grasp and close on the named object.
    Pick(String),
    /// Raise the tool to this height.
    Lift(f64),
    /// Turn a top-down tool horizontal, so a lying object held across becomes upright.
    Reorient,
    /// Put the held object down on the table with its centre at this xy.
    PlaceOnTable([f64; 2]),
    /// Drop the held object into the named cup.
    PlaceInto(String),
    /// Put the held object on top of the named object.
    PlaceOn(String),
    /// Pull the held cap along the marker axis by this distance.
    PullCap(f64),
    /// Open the gripper where it is, then back off.
    Release,
    /// Back to the start pose.
    Home,
}

/// How a segment moves the tool.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Path {
    /// Straight line and slerp of the tool pose, IK every tick (short precise moves).
    Cartesian,
    /// Joint-space interpolation to one IK solution of the goal (transit moves; this avoids
    /// dragging the wrist through its straight-wrist singularity).
    Joint,
}

#[derive(Clone, Debug)]
struct Segment {
    from: Isometry3<f64>,
    to: Isometry3<f64>,
    grip_from: f64,
    grip_to: f64,
    duration: f64,
    elapsed: f64,
    path: Path,
    /// Start and goal joints of a joint-space segment, solved when it starts.
    joints: Option<([f64; ARM_JOINTS], [f64; ARM_JOINTS])>,
}

/// A scripted demonstrator for one task and arm.
pub struct ScriptedExpert {
    task: Task,
    arm: usize,
    stages: VecDeque<Stage>,
    segments: VecDeque<Segment>,
    /// Last commanded tool pose (base frame) and gripper opening (0 closed … 1 open).
    pose: Isometry3<f64>,
    grip: f64,
    q: [f64; ARM_JOINTS],
    failure: Option<String>,
    ik: IkOptions,
    /// How the segment of the last action moved the tool.
    last_path: Option<Path>,
}

/// Top-down tool orientation: fingers point down, they close along (−sin ψ, cos ψ, 0).
fn top_down(psi: f64) -> UnitQuaternion<f64> {
    let x = Vector3::new(0.0, 0.0, -1.0);
    let y = Vector3::new(-psi.sin(), psi.cos(), 0.0);
    rotation(x, y)
}

/// Horizontal tool orientation pointing at heading ψ, fingers closing horizontally.
fn horizontal(psi: f64) -> UnitQuaternion<f64> {
    let x = Vector3::new(psi.cos(), psi.sin(), 0.0);
    let y = Vector3::new(-psi.sin(), psi.cos(), 0.0);
    rotation(x, y)
}

fn rotation(x: Vector3<f64>, y: Vector3<f64>) -> UnitQuaternion<f64> {
    let m = Matrix3::from_columns(&[x, y, x.cross(&y)]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// Of the headings `base + k·step`, the one closest to `toward`.
fn closest_heading(base: f64, step: f64, toward: f64) -> f64 {
    let n = (2.0 * PI / step).round() as usize;
    (0..n)
        .map(|k| wrap(base + k as f64 * step))
        .min_by(|a, b| wrap(a - toward).abs().total_cmp(&wrap(b - toward).abs()))
        .unwrap_or(base)
}

impl ScriptedExpert {
    /// The expert for `task` on arm `arm` of `world`.
    pub fn new(task: Task, world: &SimWorld, arm: usize) -> Self {
        let stages = Self::plan(task, world);
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| world.arms[arm].position[i]);
        Self {
            task,
            arm,
            stages: stages.into(),
            segments: VecDeque::new(),
            pose: world.ee_pose(arm),
            grip: 1.0,
            q,
            failure: None,
            ik: IkOptions {
                restarts: 0,
                max_iterations: 60,
                damping: 0.05,
                damping_floor: 1.0,
                // Keep the forearm roll on the natural branch (no wrist flip through ±π).
                joint_bounds: Some(([-PI, -PI, -PI, -1.5, -PI, -PI], [PI, PI, PI, 1.5, PI, PI])),
                ..IkOptions::default()
            },
            last_path: None,
        }
    }

    /// The task this expert demonstrates.
    pub fn task(&self) -> Task {
        self.task
    }

    /// Why the expert gave up, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Whether the last action was part of a joint-space transit (between objects and
    /// places), as opposed to a precise Cartesian move near an object (approach, grasp,
    /// place, release).
    pub fn in_transit(&self) -> bool {
        self.last_path == Some(Path::Joint)
    }

    fn plan(task: Task, world: &SimWorld) -> Vec<Stage> {
        use Stage::*;
        let s = |n: &str| n.to_string();
        let pos = |name: &str| {
            world
                .objects
                .iter()
                .find(|o| o.name == name)
                .map(|o| o.pose.translation.vector)
                .unwrap_or_default()
        };
        let mut plan = match task {
            Task::StackBlocks => vec![Pick(s("red block")), Lift(0.15), PlaceOn(s("blue block"))],
            Task::PlaceBottles => vec![
                Pick(s("green bottle")),
                Lift(0.24),
                PlaceInto(s("green cup")),
                Pick(s("blue bottle")),
                Lift(0.24),
                PlaceInto(s("blue cup")),
            ],
            Task::InsertMarker => {
                vec![Pick(s("marker")), Lift(0.26), Reorient, PlaceInto(s("cup"))]
            }
            Task::StandBottle => {
                let p = pos("bottle");
                vec![
                    Pick(s("bottle")),
                    Lift(0.2),
                    Reorient,
                    PlaceOnTable([p.x, p.y]),
                ]
            }
            Task::TransferMarker => vec![Pick(s("marker")), Lift(0.28), PlaceInto(s("target cup"))],
            Task::UncapMarker => vec![Pick(s("cap")), PullCap(0.05), Lift(0.08), Release],
            Task::RankByColor => {
                let mut v = Vec::new();
                for (name, slot) in rank_slots() {
                    v.extend([Pick(s(name)), Lift(0.24), PlaceOnTable(slot)]);
                }
                v
            }
            Task::PlaceInTriangle => {
                let (left, right, targets) = triangle_plan(world);
                vec![
                    Pick(left),
                    Lift(0.24),
                    PlaceOnTable(targets[0]),
                    Pick(right),
                    Lift(0.24),
                    PlaceOnTable(targets[1]),
                ]
            }
        };
        plan.push(Home);
        plan
    }

    /// Leader joint targets for this tick (six arm joints, leader gripper angle), or `None`
    /// when the demonstration is over (finished, or given up: see [`Self::failure`]).
    pub fn next_action(&mut self, world: &SimWorld) -> Option<[f64; JOINTS]> {
        if self.failure.is_some() {
            return None;
        }
        while self.segments.is_empty() {
            let stage = self.stages.pop_front()?;
            if let Err(e) = self.expand(&stage, world) {
                self.failure = Some(format!("{stage:?}: {e}"));
                return None;
            }
        }
        let dt = world.dt();
        let cfg = &world.station.arms[self.arm];
        let t_arm_base = cfg.t_base_arm.inverse();
        let mut seg = self.segments.pop_front()?;
        if seg.path == Path::Joint && seg.joints.is_none() {
            let goal = t_arm_base * seg.to;
            let opts = IkOptions {
                restarts: 30,
                max_iterations: 200,
                damping_floor: 0.0,
                ..self.ik
            };
            match cfg.follower.solve_ik(&goal, &self.q, &opts) {
                Ok(q) => seg.joints = Some((self.q, q)),
                Err(e) => {
                    self.failure = Some(format!(
                        "no IK solution for {:?}: {e}",
                        seg.to.translation.vector
                    ));
                    return None;
                }
            }
        }
        seg.elapsed += dt;
        self.last_path = Some(seg.path);
        let s = (seg.elapsed / seg.duration).min(1.0);
        // Minimum-jerk timing.
        let a = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
        self.grip = seg.grip_from + (seg.grip_to - seg.grip_from) * a;
        if let Some((q0, q1)) = seg.joints {
            self.q = std::array::from_fn(|i| q0[i] + (q1[i] - q0[i]) * a);
            self.pose = cfg.t_base_arm * cfg.follower.ee_pose(&self.q);
        } else {
            let t = seg
                .from
                .translation
                .vector
                .lerp(&seg.to.translation.vector, a);
            let r = seg.from.rotation.slerp(&seg.to.rotation, a);
            self.pose = Isometry3::from_parts(Translation3::from(t), r);
            match cfg
                .follower
                .solve_ik(&(t_arm_base * self.pose), &self.q, &self.ik)
            {
                Ok(q) => self.q = q,
                Err(e)
                    if e.position_error_m < IK_ACCEPT_POSITION_M
                        && e.rotation_error_rad < IK_ACCEPT_ROTATION_RAD =>
                {
                    self.q = e.best
                }
                Err(e) => {
                    self.failure = Some(format!(
                        "IK failed at {:?}: {e}",
                        self.pose.translation.vector
                    ));
                    return None;
                }
            }
        }
        if s < 1.0 {
            self.segments.push_front(seg);
        }
        let mut out = [0.0; JOINTS];
        out[..ARM_JOINTS].copy_from_slice(&self.q);
        out[6] = cfg.gripper.leader_unnormalize(self.grip);
        Some(out)
    }

    fn push_move(&mut self, to: Isometry3<f64>, grip: f64, slow: f64) {
        self.push(to, grip, slow, Path::Cartesian);
    }

    fn push_transit(&mut self, to: Isometry3<f64>, grip: f64) {
        self.push(to, grip, 1.3, Path::Joint);
    }

    fn push(&mut self, to: Isometry3<f64>, grip: f64, slow: f64, path: Path) {
        let from = self.segments.back().map_or(self.pose, |s| s.to);
        let grip_from = self.segments.back().map_or(self.grip, |s| s.grip_to);
        let dist = (to.translation.vector - from.translation.vector).norm();
        let angle = from.rotation.angle_to(&to.rotation);
        let mut duration = (dist / LINEAR_SPEED)
            .max(angle / ANGULAR_SPEED)
            .max(MIN_MOVE_S)
            * slow;
        if (grip - grip_from).abs() > 0.05 && dist < 1e-6 {
            duration = duration.max(GRIP_S);
        }
        self.segments.push_back(Segment {
            from,
            to,
            grip_from,
            grip_to: grip,
            duration,
            elapsed: 0.0,
            path,
            joints: None,
        });
    }

    fn end_pose(&self) -> Isometry3<f64> {
        self.segments.back().map_or(self.pose, |s| s.to)
    }

    fn object(&self, world: &SimWorld, name: &str) -> Result<usize, String> {
        world
            .objects
            .iter()
            .position(|o| o.name == name)
            .ok_or_else(|| format!("no object named `{name}`"))
    }

    fn expand(&mut self, stage: &Stage, world: &SimWorld) -> Result<(), String> {
        let held = world.arms[self.arm].grasp;
        let arm_base = world.station.arms[self.arm].t_base_arm.translation.vector;
        match stage {
            Stage::Pick(name) => {
                let i = self.object(world, name)?;
                let o = &world.objects[i];
                let c = o.pose.translation.vector;
                let azimuth = (c.y - arm_base.y).atan2(c.x - arm_base.x);
                let axis = axis_of(&o.pose);
                let upright = axis.z.abs() > 0.9;
                let (rot, tcp) = if o.role == ObjectRole::Block {
                    let yaw = (o.pose.rotation * Vector3::x())
                        .y
                        .atan2((o.pose.rotation * Vector3::x()).x);
                    (
                        top_down(closest_heading(yaw, FRAC_PI_2, azimuth)),
                        Vector3::new(c.x, c.y, c.z.max(MIN_TCP_Z)),
                    )
                } else if upright && o.role == ObjectRole::MarkerBody {
                    let top = c.z + o.shape.half_extent_along(&Vector3::z());
                    (horizontal(azimuth), Vector3::new(c.x, c.y, top - 0.024))
                } else if upright {
                    let top = c.z + o.shape.half_extent_along(&Vector3::z());
                    (top_down(azimuth), Vector3::new(c.x, c.y, top - 0.015))
                } else {
                    let heading = axis.y.atan2(axis.x);
                    (
                        top_down(closest_heading(heading, PI, azimuth)),
                        Vector3::new(c.x, c.y, c.z.max(MIN_TCP_Z)),
                    )
                };
                let grasp = Isometry3::from_parts(Translation3::from(tcp), rot);
                // From above: a standing marker slides up between the horizontal fingers.
                let pre = Isometry3::from_parts(
                    Translation3::from(tcp + Vector3::new(0.0, 0.0, 0.1)),
                    rot,
                );
                self.push_transit(pre, 1.0);
                self.push_move(grasp, 1.0, 1.5);
                self.push_move(grasp, 0.0, 1.0);
                self.push_move(grasp, 0.0, 0.5);
            }
            Stage::Lift(z) => {
                let mut p = self.end_pose();
                p.translation.z = *z;
                self.push_move(p, 0.0, 1.0);
            }
            Stage::Reorient => {
                // Any horizontal heading turns the held axis (tool z) vertical; pointing
                // radially away from the arm keeps the wrist roll small.
                let p = self.end_pose();
                let heading = (p.translation.y - arm_base.y).atan2(p.translation.x - arm_base.x);
                self.push_transit(
                    Isometry3::from_parts(p.translation, horizontal(heading)),
                    0.0,
                );
            }
            Stage::PlaceOnTable(xy) => {
                let g = held.ok_or("nothing held to place")?;
                let rot = self.end_pose().rotation;
                let half = world.objects[g.object].shape.half_extent_along_base(
                    &(Isometry3::from_parts(Translation3::identity(), rot) * g.t_ee_obj),
                    &Unit::new_unchecked(Vector3::z()),
                );
                self.place(Vector3::new(xy[0], xy[1], half + 0.004), &g.t_ee_obj, 0.08);
            }
            Stage::PlaceInto(cup) => {
                let g = held.ok_or("nothing held to place")?;
                let c = self.object(world, cup)?;
                let cp = world.objects[c].pose.translation.vector;
                let top = cp.z + world.objects[c].shape.half_extent_along(&Vector3::z());
                let rot = self.end_pose().rotation;
                let obj = Isometry3::from_parts(Translation3::identity(), rot) * g.t_ee_obj;
                let half = world.objects[g.object]
                    .shape
                    .half_extent_along_base(&obj, &Unit::new_unchecked(Vector3::z()));
                self.place(
                    Vector3::new(cp.x, cp.y, top + 0.012 + half),
                    &g.t_ee_obj,
                    0.0,
                );
            }
            Stage::PlaceOn(name) => {
                let g = held.ok_or("nothing held to place")?;
                let b = self.object(world, name)?;
                let bp = world.objects[b].pose.translation.vector;
                let top = bp.z
                    + world.objects[b].shape.half_extent_along_base(
                        &world.objects[b].pose,
                        &Unit::new_unchecked(Vector3::z()),
                    );
                let half = world.objects[g.object]
                    .shape
                    .half_extent_along(&Vector3::z());
                self.place(
                    Vector3::new(bp.x, bp.y, top + 0.004 + half),
                    &g.t_ee_obj,
                    0.06,
                );
            }
            Stage::PullCap(distance) => {
                let g = held.ok_or("no cap held")?;
                let (body, _) = world.objects[g.object]
                    .joined_to
                    .ok_or("the cap is not on a marker")?;
                let out = world.objects[g.object].pose.translation.vector
                    - world.objects[body].pose.translation.vector;
                let out = Vector3::new(out.x, out.y, 0.0).normalize();
                let mut p = self.end_pose();
                p.translation.vector += out * *distance;
                self.push_move(p, 0.0, 2.0);
            }
            Stage::Release => {
                let p = self.end_pose();
                self.push_move(p, 1.0, 1.0);
                self.retreat();
            }
            Stage::Home => {
                let cfg = &world.station.arms[self.arm];
                let home = cfg.t_base_arm * cfg.follower.ee_pose(&START_POSE);
                self.push_transit(home, 1.0);
            }
        }
        Ok(())
    }

    /// Moves the held object over `obj_pos`, lowers by `descend` to it, opens, backs off.
    fn place(&mut self, obj_pos: Vector3<f64>, t_ee_obj: &Isometry3<f64>, descend: f64) {
        let rot = self.end_pose().rotation;
        let tcp = obj_pos - rot * t_ee_obj.translation.vector;
        let carry_z = self.end_pose().translation.z.max(tcp.z + descend);
        let over = Isometry3::from_parts(Translation3::new(tcp.x, tcp.y, carry_z), rot);
        self.push_transit(over, 0.0);
        self.push_move(
            Isometry3::from_parts(Translation3::from(tcp), rot),
            0.0,
            1.5,
        );
        self.push_move(
            Isometry3::from_parts(Translation3::from(tcp), rot),
            1.0,
            1.0,
        );
        self.retreat();
    }

    /// Backs the tool away from what it just let go: up, and back along a horizontal tool.
    fn retreat(&mut self) {
        let mut p = self.end_pose();
        let x = p.rotation * Vector3::x();
        if x.z.abs() < 0.5 {
            p.translation.vector -= x * 0.08;
        }
        p.translation.z += 0.08;
        self.push_move(p, 1.0, 1.0);
    }
}

/// Place-in-triangle: the left and right bottles (by y) and where they go, given the middle
/// bottle as the anchor vertex.
pub fn triangle_plan(world: &SimWorld) -> (String, String, [[f64; 2]; 2]) {
    let mut bottles: Vec<_> = world
        .objects
        .iter()
        .filter(|o| o.role == ObjectRole::Bottle && o.shape == BOTTLE && o.name.ends_with("bottle"))
        .collect();
    bottles.sort_by(|a, b| b.pose.translation.y.total_cmp(&a.pose.translation.y));
    if bottles.len() < 3 {
        return (String::new(), String::new(), [[0.0; 2]; 2]);
    }
    let anchor = bottles[1].pose.translation.vector;
    let targets = triangle_targets([anchor.x, anchor.y]);
    (bottles[0].name.clone(), bottles[2].name.clone(), targets)
}
