//! The deterministic simulated ALOHA2 station: follower arms tracking joint targets under
//! velocity and acceleration limits, tabletop objects, and the grasp model.
//!
//! Grasp model: when the closing fingers meet an object that lies between them, the object
//! is attached to the tool link. A free object off the middle of the opening is met by the
//! nearer finger first and slides along the table with it until the other finger meets it,
//! as a block between a real gripper's fingers does. The grasped object stays attached until
//! the fingers open past its width, then it settles ([`super::settle`]). A marker cap joined to its body comes off when the gripper
//! holding the cap pulls it along the marker's axis by more than [`UNCAP_DISTANCE_M`].
//! Objects do not push each other (the world is kinematic).

use super::objects::SimObject;
use super::settle::settle;
use crate::station::StationConfig;
use crate::station::arm::{ARM_JOINTS, JOINTS, JointLimits, JointState, START_POSE};
use nalgebra::{Isometry3, Unit, Vector3};

/// Pull along the marker axis that separates a joined cap (m).
pub const UNCAP_DISTANCE_M: f64 = 0.015;
/// Acceleration limit of the arm joints (rad/s²).
pub const ARM_ACCELERATION: f64 = 12.0;
/// Velocity and acceleration limits of the gripper motor (rad/s, rad/s²).
pub const GRIPPER_VELOCITY: f64 = 5.0;
pub const GRIPPER_ACCELERATION: f64 = 60.0;
/// Finger region around the tool centre point, in the tool frame: x along the fingers, z across.
const FINGER_X: (f64, f64) = (-0.0276, 0.0224);
const FINGER_HALF_Z: f64 = 0.011;

/// Body id of the table; arm links and objects follow (see [`SimWorld::body_poses`]).
pub const TABLE_BODY_ID: u16 = 1;
/// First body id of arm `a`'s links: `ARM_BODY_BASE + 64·a + link index`.
pub const ARM_BODY_BASE: u16 = 10;
/// Body id of object `i`: `OBJECT_BODY_BASE + i`.
pub const OBJECT_BODY_BASE: u16 = 200;

/// An object held by a gripper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp {
    pub object: usize,
    /// T_ee_obj at the moment of grasping.
    pub t_ee_obj: Isometry3<f64>,
    /// Half width of the object between the fingers (m).
    pub half_width: f64,
    /// How far a joined cap has been pulled off so far (m).
    pub separation: f64,
}

/// State of one simulated follower arm.
#[derive(Clone, Debug, PartialEq)]
pub struct SimArm {
    /// Six arm joints then the gripper motor angle (rad).
    pub position: [f64; JOINTS],
    pub velocity: [f64; JOINTS],
    /// Current joint targets (already clamped to the limits).
    pub target: [f64; JOINTS],
    /// Finger opening (m): distance of each finger's inner face from the centre line.
    pub finger: f64,
    pub grasp: Option<Grasp>,
    limits: JointLimits,
    max_velocity: [f64; JOINTS],
    max_acceleration: [f64; JOINTS],
}

/// A body's pose at one instant, for recording and ground-truth point tracks.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyPose {
    pub id: u16,
    pub name: String,
    /// T_base_body.
    pub pose: Isometry3<f64>,
}

/// The simulated station.
#[derive(Clone, Debug)]
pub struct SimWorld {
    pub station: StationConfig,
    pub arms: Vec<SimArm>,
    pub objects: Vec<SimObject>,
    /// Simulation time (ns), advanced by [`SimWorld::step`].
    pub time_ns: u64,
    dt: f64,
}

impl SimWorld {
    /// A world with every follower at ALOHA's start pose, grippers open, objects as given
    /// (each is settled onto its support first).
    pub fn new(station: StationConfig, objects: Vec<SimObject>) -> Self {
        let arms = station
            .arms
            .iter()
            .map(|a| {
                let (lo, hi) = a.follower.arm_limits();
                let vel = a.follower.arm_velocity_limits();
                let g = a.gripper;
                let (g_lo, g_hi) = (g.follower_close.min(g.follower_open), g.follower_close.max(g.follower_open));
                let mut position = [0.0; JOINTS];
                position[..ARM_JOINTS].copy_from_slice(&START_POSE);
                position[6] = g.follower_open;
                let limits = JointLimits {
                    lower: std::array::from_fn(|i| if i < ARM_JOINTS { lo[i] } else { g_lo }),
                    upper: std::array::from_fn(|i| if i < ARM_JOINTS { hi[i] } else { g_hi }),
                    max_step: std::array::from_fn(|i| if i < ARM_JOINTS { vel[i] } else { GRIPPER_VELOCITY } / station.control_hz),
                };
                SimArm {
                    position,
                    velocity: [0.0; JOINTS],
                    target: position,
                    finger: g.follower_to_finger(position[6]),
                    grasp: None,
                    limits,
                    max_velocity: std::array::from_fn(|i| if i < ARM_JOINTS { vel[i] } else { GRIPPER_VELOCITY }),
                    max_acceleration: std::array::from_fn(|i| if i < ARM_JOINTS { ARM_ACCELERATION } else { GRIPPER_ACCELERATION }),
                }
            })
            .collect();
        let dt = 1.0 / station.control_hz;
        let mut world = Self {
            station,
            arms,
            objects,
            time_ns: 0,
            dt,
        };
        for i in 0..world.objects.len() {
            if world.objects[i].joined_to.is_none() {
                settle(&mut world.objects, i, &world.station.table);
            }
        }
        world.update_joined();
        world
    }

    /// Control period (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Joint limits of arm `arm` (position, and rate per control tick).
    pub fn limits(&self, arm: usize) -> &JointLimits {
        &self.arms[arm].limits
    }

    /// Sets follower joint targets of `arm` (six joints + gripper motor angle), clamped to
    /// the joint limits and to at most one tick of velocity away from the previous target.
    pub fn command(&mut self, arm: usize, target: &[f64; JOINTS]) {
        let a = &mut self.arms[arm];
        a.target = a.limits.clamp_step(&a.target, target);
    }

    /// Measured joint state of `arm`.
    pub fn joint_state(&self, arm: usize) -> JointState {
        let a = &self.arms[arm];
        JointState {
            position: a.position,
            velocity: a.velocity,
            effort: [0.0; JOINTS],
        }
    }

    /// T_base_ee of `arm`'s tool centre point.
    pub fn ee_pose(&self, arm: usize) -> Isometry3<f64> {
        let cfg = &self.station.arms[arm];
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| self.arms[arm].position[i]);
        cfg.t_base_arm * cfg.follower.ee_pose(&q)
    }

    /// T_base_cam of a camera now (wrist cameras move with their arm).
    pub fn camera_pose(&self, camera: usize) -> Isometry3<f64> {
        self.station.cameras[camera]
            .mount
            .t_base_cam(|arm| Some(self.ee_pose(arm)))
            .expect("a wrist camera's arm exists (checked when the station loads)")
    }

    /// T_base_link of every link of `arm`'s follower.
    pub fn link_poses(&self, arm: usize) -> Vec<Isometry3<f64>> {
        let cfg = &self.station.arms[arm];
        let q: [f64; ARM_JOINTS] = std::array::from_fn(|i| self.arms[arm].position[i]);
        cfg.follower
            .link_poses(&q, self.arms[arm].finger)
            .into_iter()
            .map(|p| cfg.t_base_arm * p)
            .collect()
    }

    /// Pose of every body: the table, each follower link, each object (ids as documented on
    /// [`TABLE_BODY_ID`], [`ARM_BODY_BASE`], [`OBJECT_BODY_BASE`]).
    pub fn body_poses(&self) -> Vec<BodyPose> {
        let t = &self.station.table;
        let mut out = vec![BodyPose {
            id: TABLE_BODY_ID,
            name: "table".into(),
            pose: t.t_base_table(),
        }];
        for (a, cfg) in self.station.arms.iter().enumerate() {
            for (l, pose) in self.link_poses(a).into_iter().enumerate() {
                out.push(BodyPose {
                    id: ARM_BODY_BASE + 64 * a as u16 + l as u16,
                    name: format!("{}/{}", cfg.name, cfg.follower.links[l].name),
                    pose,
                });
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            out.push(BodyPose {
                id: OBJECT_BODY_BASE + i as u16,
                name: o.name.clone(),
                pose: o.pose,
            });
        }
        out
    }

    /// Advances the world by one control period.
    pub fn step(&mut self) {
        for a in 0..self.arms.len() {
            let before = self.ee_pose(a);
            self.track_targets(a);
            let after = self.ee_pose(a);
            self.update_gripper(a, &after);
            self.move_held(a, &before, &after);
        }
        self.update_joined();
        self.time_ns += (self.dt * 1e9).round() as u64;
    }

    /// Each joint moves toward its target without exceeding its velocity or acceleration
    /// limit and without overshooting.
    fn track_targets(&mut self, arm: usize) {
        let dt = self.dt;
        let a = &mut self.arms[arm];
        for i in 0..JOINTS {
            let e = a.target[i] - a.position[i];
            let (vmax, amax) = (a.max_velocity[i], a.max_acceleration[i]);
            let desired = e.signum() * vmax.min((2.0 * amax * e.abs()).sqrt()).min(e.abs() / dt);
            let v = desired.clamp(a.velocity[i] - amax * dt, a.velocity[i] + amax * dt);
            let v = if e.abs() < 1e-12 { 0.0 } else { v };
            let next = a.position[i] + v * dt;
            // Never step past the target.
            let next = if (a.target[i] - next) * e < 0.0 {
                a.target[i]
            } else {
                next
            };
            a.velocity[i] = (next - a.position[i]) / dt;
            a.position[i] = next.clamp(a.limits.lower[i], a.limits.upper[i]);
        }
    }

    fn update_gripper(&mut self, arm: usize, t_base_ee: &Isometry3<f64>) {
        let g = self.station.arms[arm].gripper;
        let commanded = g.follower_to_finger(self.arms[arm].position[6]);
        if let Some(grasp) = self.arms[arm].grasp {
            if commanded > grasp.half_width + 0.004 {
                self.release(arm);
                self.arms[arm].finger = commanded;
            } else {
                self.arms[arm].finger = commanded.max(grasp.half_width);
            }
            return;
        }
        let previous = self.arms[arm].finger;
        let closing_axis = Unit::new_normalize(t_base_ee.rotation * Vector3::y());
        let mut best: Option<(usize, f64, f64)> = None;
        let mut pushed = Vec::new();
        for (i, o) in self.objects.iter().enumerate() {
            if !o.graspable || o.held {
                continue;
            }
            let c = t_base_ee.inverse_transform_point(&o.pose.translation.vector.into());
            let ex = o.shape.half_extent_along_base(
                &o.pose,
                &Unit::new_normalize(t_base_ee.rotation * Vector3::x()),
            );
            let ez = o.shape.half_extent_along_base(
                &o.pose,
                &Unit::new_normalize(t_base_ee.rotation * Vector3::z()),
            );
            let ey = o.shape.half_extent_along_base(&o.pose, &closing_axis);
            let overlaps_x = c.x + ex >= FINGER_X.0 && c.x - ex <= FINGER_X.1;
            let overlaps_z = (c.z).abs() <= ez + FINGER_HALF_Z;
            let between = c.y.abs() + ey <= previous + 1e-4;
            if !(overlaps_x && overlaps_z && between) {
                continue;
            }
            if commanded <= ey + 0.0005 {
                let dist = c.coords.norm();
                if best.is_none_or(|(_, _, d)| dist < d) {
                    best = Some((i, ey, dist));
                }
            } else if commanded < c.y.abs() + ey && o.inside.is_none() && o.joined_to.is_none() {
                // The nearer finger reached the object first and slides it toward the middle.
                pushed.push((i, c.y.signum() * (commanded - ey) - c.y));
            }
        }
        for (i, shift) in pushed {
            if best.is_some_and(|(b, _, _)| b == i) {
                continue;
            }
            let mut along_table = closing_axis.into_inner() * shift;
            along_table.z = 0.0;
            self.objects[i].pose.translation.vector += along_table;
        }
        match best {
            Some((i, half_width, _)) => {
                // The closing fingers centre the object between them.
                let mut t_ee_obj = t_base_ee.inverse() * self.objects[i].pose;
                t_ee_obj.translation.y = 0.0;
                self.objects[i].pose = t_base_ee * t_ee_obj;
                self.objects[i].held = true;
                self.objects[i].inside = None;
                self.arms[arm].grasp = Some(Grasp {
                    object: i,
                    t_ee_obj,
                    half_width,
                    separation: 0.0,
                });
                self.arms[arm].finger = half_width;
            }
            None => self.arms[arm].finger = commanded,
        }
    }

    fn move_held(&mut self, arm: usize, before: &Isometry3<f64>, after: &Isometry3<f64>) {
        let Some(mut grasp) = self.arms[arm].grasp else {
            return;
        };
        let i = grasp.object;
        self.objects[i].pose = after * grasp.t_ee_obj;
        if let Some((body, t_body_cap)) = self.objects[i].joined_to {
            // Holding a joined cap: the pull along the marker axis separates it, the rest of
            // the motion carries the body along.
            let delta = after.translation.vector - before.translation.vector;
            let out = (self.objects[body].pose * t_body_cap).translation.vector
                - self.objects[body].pose.translation.vector;
            let out = if out.norm() > 1e-9 {
                out.normalize()
            } else {
                Vector3::z()
            };
            let along = delta.dot(&out).max(0.0);
            grasp.separation += along;
            self.objects[body].pose.translation.vector += delta - out * along;
            if grasp.separation > UNCAP_DISTANCE_M {
                self.objects[i].joined_to = None;
                settle(&mut self.objects, body, &self.station.table);
            }
            self.arms[arm].grasp = Some(grasp);
        }
    }

    fn release(&mut self, arm: usize) {
        let Some(grasp) = self.arms[arm].grasp.take() else {
            return;
        };
        let i = grasp.object;
        self.objects[i].held = false;
        // A cap still on its body releases the whole marker.
        let root = self.objects[i].joined_to.map_or(i, |(body, _)| body);
        settle(&mut self.objects, root, &self.station.table);
    }

    /// Joined caps follow their marker body unless the cap itself is held.
    fn update_joined(&mut self) {
        for i in 0..self.objects.len() {
            if let (Some((body, t_body_cap)), false) =
                (self.objects[i].joined_to, self.objects[i].held)
            {
                self.objects[i].pose = self.objects[body].pose * t_body_cap;
            }
        }
    }
}
