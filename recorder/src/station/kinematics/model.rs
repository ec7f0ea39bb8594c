//! An arm's kinematic tree read from its URDF, with forward kinematics and the Jacobian.

use crate::station::arm::{ARM_JOINTS, JOINT_NAMES};
use nalgebra::{Isometry3, Matrix6xX, Translation3, Unit, UnitQuaternion, Vector3};
use thiserror::Error;

/// Name of the tool-centre-point link in our URDFs.
pub const EE_LINK: &str = "ee_gripper_link";
/// Name of the driven finger joint (the other finger mimics it).
pub const FINGER_JOINT: &str = "left_finger";

/// Errors while reading a robot description.
#[derive(Debug, Error)]
pub enum RobotError {
    #[error("{origin}: not a valid URDF: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: {message}")]
    Structure { origin: String, message: String },
}

/// Kind of a joint, as in URDF (floating/planar joints are rejected).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Fixed,
    Revolute,
    Continuous,
    Prismatic,
}

/// A primitive shape in its visual frame (URDF: box sizes are full extents, cylinders along z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Box { half_extents: Vector3<f64> },
    Cylinder { radius: f64, length: f64 },
    Sphere { radius: f64 },
}

/// One visual element of a link: shape, pose in the link frame and colour.
#[derive(Clone, Debug, PartialEq)]
pub struct Visual {
    pub shape: Shape,
    /// T_link_visual.
    pub origin: Isometry3<f64>,
    pub color: [u8; 3],
}

/// A link: name, mass (kg) and visuals.
#[derive(Clone, Debug, PartialEq)]
pub struct Link {
    pub name: String,
    pub mass: f64,
    pub visuals: Vec<Visual>,
}

/// A joint between two links. `origin` is T_parent_joint; the motion is about/along `axis`
/// expressed in the joint frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    pub origin: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    /// `(source joint index, multiplier, offset)` for mimic joints.
    pub mimic: Option<(usize, f64, f64)>,
}

/// One arm: links, joints in topological order (every parent before its child), the six arm
/// joints in ALOHA order and the tool link.
#[derive(Clone, Debug)]
pub struct ArmModel {
    pub name: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    /// Indices into `joints` of waist … wrist_rotate.
    pub arm_joints: [usize; ARM_JOINTS],
    /// Index into `joints` of the driven finger joint, if the URDF has one.
    pub finger_joint: Option<usize>,
    /// Index into `links` of the tool centre point.
    pub ee_link: usize,
    root: usize,
}

fn pose_of(p: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}

impl ArmModel {
    /// Reads a URDF; `origin` names the file in errors.
    pub fn from_urdf_str(text: &str, origin: &str) -> Result<Self, RobotError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| RobotError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let bad = |message: String| RobotError::Structure {
            origin: origin.to_string(),
            message,
        };
        let material_color = |m: &urdf_rs::Material| -> Option<[u8; 3]> {
            let c = m.color.as_ref().or_else(|| {
                robot
                    .materials
                    .iter()
                    .find(|rm| rm.name == m.name)
                    .and_then(|rm| rm.color.as_ref())
            })?;
            Some(std::array::from_fn(|i| {
                (c.rgba[i].clamp(0.0, 1.0) * 255.0).round() as u8
            }))
        };
        let mut links = Vec::with_capacity(robot.links.len());
        for l in &robot.links {
            let mut visuals = Vec::new();
            for v in &l.visual {
                let shape = match &v.geometry {
                    urdf_rs::Geometry::Box { size } => Shape::Box {
                        half_extents: Vector3::new(size[0], size[1], size[2]) / 2.0,
                    },
                    urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
                        radius: *radius,
                        length: *length,
                    },
                    urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
                    other => {
                        return Err(bad(format!(
                            "link `{}`: unsupported visual geometry {other:?} (use box, cylinder or sphere)",
                            l.name
                        )));
                    }
                };
                let color = v
                    .material
                    .as_ref()
                    .and_then(material_color)
                    .unwrap_or([160, 160, 160]);
                visuals.push(Visual {
                    shape,
                    origin: pose_of(&v.origin),
                    color,
                });
            }
            links.push(Link {
                name: l.name.clone(),
                mass: l.inertial.mass.value,
                visuals,
            });
        }
        let link_index = |name: &str| links.iter().position(|l| l.name == name);
        let mut unordered = Vec::with_capacity(robot.joints.len());
        for j in &robot.joints {
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(bad(format!(
                        "joint `{}`: unsupported type {other:?}",
                        j.name
                    )));
                }
            };
            let parent = link_index(&j.parent.link).ok_or_else(|| {
                bad(format!(
                    "joint `{}`: unknown parent link `{}`",
                    j.name, j.parent.link
                ))
            })?;
            let child = link_index(&j.child.link).ok_or_else(|| {
                bad(format!(
                    "joint `{}`: unknown child link `{}`",
                    j.name, j.child.link
                ))
            })?;
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            if kind != JointKind::Fixed && axis.norm() < 1e-9 {
                return Err(bad(format!("joint `{}`: zero axis", j.name)));
            }
            let (lower, upper) = match kind {
                JointKind::Revolute | JointKind::Prismatic => (j.limit.lower, j.limit.upper),
                _ => (f64::NEG_INFINITY, f64::INFINITY),
            };
            if lower > upper {
                return Err(bad(format!(
                    "joint `{}`: lower limit {lower} > upper {upper}",
                    j.name
                )));
            }
            unordered.push((
                j,
                Joint {
                    name: j.name.clone(),
                    kind,
                    parent,
                    child,
                    origin: pose_of(&j.origin),
                    axis: Unit::new_normalize(if kind == JointKind::Fixed {
                        Vector3::z()
                    } else {
                        axis
                    }),
                    lower,
                    upper,
                    velocity: j.limit.velocity,
                    mimic: None,
                },
            ));
        }
        // Topological order from the unique root link.
        let is_child: Vec<bool> = (0..links.len())
            .map(|i| unordered.iter().any(|(_, j)| j.child == i))
            .collect();
        let roots: Vec<usize> = (0..links.len()).filter(|&i| !is_child[i]).collect();
        if roots.len() != 1 {
            return Err(bad(format!(
                "expected one root link, found {}",
                roots.len()
            )));
        }
        let root = roots[0];
        let mut joints: Vec<Joint> = Vec::with_capacity(unordered.len());
        let mut reached = vec![false; links.len()];
        reached[root] = true;
        let mut raw: Vec<&urdf_rs::Joint> = Vec::new();
        while joints.len() < unordered.len() {
            let before = joints.len();
            for (src, j) in &unordered {
                if reached[j.parent] && !reached[j.child] {
                    reached[j.child] = true;
                    joints.push(j.clone());
                    raw.push(src);
                }
            }
            if joints.len() == before {
                return Err(bad("the joints do not form a tree".into()));
            }
        }
        for (i, src) in raw.iter().enumerate() {
            if let Some(m) = &src.mimic {
                let source = joints
                    .iter()
                    .position(|j| j.name == m.joint)
                    .ok_or_else(|| {
                        bad(format!(
                            "joint `{}` mimics unknown joint `{}`",
                            src.name, m.joint
                        ))
                    })?;
                joints[i].mimic =
                    Some((source, m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0)));
            }
        }
        let mut arm_joints = [0; ARM_JOINTS];
        for (slot, name) in arm_joints.iter_mut().zip(JOINT_NAMES) {
            *slot = joints
                .iter()
                .position(|j| j.name == name && j.kind != JointKind::Fixed)
                .ok_or_else(|| bad(format!("missing movable arm joint `{name}`")))?;
        }
        let ee_link =
            link_index(EE_LINK).ok_or_else(|| bad(format!("missing tool link `{EE_LINK}`")))?;
        let model = Self {
            name: robot.name.clone(),
            finger_joint: joints.iter().position(|j| j.name == FINGER_JOINT),
            links,
            joints,
            arm_joints,
            ee_link,
            root,
        };
        let chain = model.chain_to(ee_link);
        for &a in &model.arm_joints {
            if !chain.contains(&a) {
                return Err(bad(format!(
                    "arm joint `{}` is not on the chain to `{EE_LINK}`",
                    model.joints[a].name
                )));
            }
        }
        Ok(model)
    }

    /// Lower and upper limits of the six arm joints.
    pub fn arm_limits(&self) -> ([f64; ARM_JOINTS], [f64; ARM_JOINTS]) {
        (
            self.arm_joints.map(|j| self.joints[j].lower),
            self.arm_joints.map(|j| self.joints[j].upper),
        )
    }

    /// Velocity limits of the six arm joints.
    pub fn arm_velocity_limits(&self) -> [f64; ARM_JOINTS] {
        self.arm_joints.map(|j| self.joints[j].velocity)
    }

    /// Limits of the driven finger joint (metres), `(0, 0)` without fingers.
    pub fn finger_limits(&self) -> (f64, f64) {
        self.finger_joint
            .map(|j| (self.joints[j].lower, self.joints[j].upper))
            .unwrap_or((0.0, 0.0))
    }

    /// Index of a link by name.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Joint indices from the root to `link`, root first.
    fn chain_to(&self, link: usize) -> Vec<usize> {
        let mut chain = Vec::new();
        let mut at = link;
        while at != self.root {
            let j = self
                .joints
                .iter()
                .position(|j| j.child == at)
                .expect("tree checked at load");
            chain.push(j);
            at = self.joints[j].parent;
        }
        chain.reverse();
        chain
    }

    fn joint_values(&self, arm: &[f64; ARM_JOINTS], finger: f64) -> Vec<f64> {
        let mut values = vec![0.0; self.joints.len()];
        for (k, &j) in self.arm_joints.iter().enumerate() {
            values[j] = arm[k];
        }
        if let Some(f) = self.finger_joint {
            values[f] = finger;
        }
        for (i, j) in self.joints.iter().enumerate() {
            if let Some((src, mul, off)) = j.mimic {
                values[i] = values[src] * mul + off;
            }
        }
        values
    }

    fn joint_motion(joint: &Joint, value: f64) -> Isometry3<f64> {
        match joint.kind {
            JointKind::Fixed => Isometry3::identity(),
            JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&joint.axis, value),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(joint.axis.into_inner() * value),
                UnitQuaternion::identity(),
            ),
        }
    }

    /// T_base_link of every link (indexed like `links`) for the six arm joint angles and the
    /// finger opening in metres. The gripper's cosmetic prop joint stays at 0.
    pub fn link_poses(&self, arm: &[f64; ARM_JOINTS], finger: f64) -> Vec<Isometry3<f64>> {
        let values = self.joint_values(arm, finger);
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        for (i, j) in self.joints.iter().enumerate() {
            poses[j.child] = poses[j.parent] * j.origin * Self::joint_motion(j, values[i]);
        }
        poses
    }

    /// T_base_ee: pose of the tool centre point (`ee_gripper_link`).
    pub fn ee_pose(&self, arm: &[f64; ARM_JOINTS]) -> Isometry3<f64> {
        let mut pose = Isometry3::identity();
        for j in self.chain_to(self.ee_link) {
            let joint = &self.joints[j];
            let value = self
                .arm_joints
                .iter()
                .position(|&a| a == j)
                .map_or(0.0, |k| arm[k]);
            pose = pose * joint.origin * Self::joint_motion(joint, value);
        }
        pose
    }

    /// Geometric Jacobian of the tool centre point in the base frame: rows are linear velocity
    /// (3) then angular velocity (3); columns the six arm joints.
    pub fn jacobian(&self, arm: &[f64; ARM_JOINTS]) -> Matrix6xX<f64> {
        let mut frames = Vec::with_capacity(ARM_JOINTS);
        let mut pose = Isometry3::identity();
        for j in self.chain_to(self.ee_link) {
            let joint = &self.joints[j];
            let joint_frame = pose * joint.origin;
            let value = match self.arm_joints.iter().position(|&a| a == j) {
                Some(k) => {
                    frames.push((k, joint_frame));
                    arm[k]
                }
                None => 0.0,
            };
            pose = joint_frame * Self::joint_motion(joint, value);
        }
        let p_ee = pose.translation.vector;
        let mut jac = Matrix6xX::zeros(ARM_JOINTS);
        for (k, frame) in frames {
            let joint = &self.joints[self.arm_joints[k]];
            let axis = frame.rotation * joint.axis.into_inner();
            let column = match joint.kind {
                JointKind::Prismatic => [axis, Vector3::zeros()],
                _ => [axis.cross(&(p_ee - frame.translation.vector)), axis],
            };
            jac.fixed_view_mut::<3, 1>(0, k).copy_from(&column[0]);
            jac.fixed_view_mut::<3, 1>(3, k).copy_from(&column[1]);
        }
        jac
    }
}
