//! The drawable primitives of one [`DebugFrame`]: coloured points, line segments and shaded
//! triangles in the world frame, one list per kind, built on the CPU.

use crate::debug_frame::{DebugFrame, EePathStep};
use geomvla_recorder::sim::raster::{Mesh, turbo};
use geomvla_recorder::station::kinematics::Shape;
use nalgebra::{Isometry3, Point3, Vector3};

/// One vertex (or point): world position and RGBA8 colour; 16 bytes on the GPU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vertex {
    pub position: [f32; 3],
    pub color: [u8; 4],
}

impl Vertex {
    fn new(p: &Point3<f64>, rgb: [u8; 3]) -> Self {
        Self {
            position: [p.x as f32, p.y as f32, p.z as f32],
            color: [rgb[0], rgb[1], rgb[2], 255],
        }
    }
}

impl Vertex {
    /// Appends the GPU layout (`float32x3`, `unorm8x4`, little-endian; 16 bytes).
    pub fn write_to(&self, out: &mut Vec<u8>) {
        for c in self.position {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&self.color);
    }
}

/// Serialises vertices in the GPU layout of [`Vertex::write_to`].
pub fn vertex_bytes(vertices: &[Vertex]) -> Vec<u8> {
    let mut out = Vec::with_capacity(vertices.len() * 16);
    for v in vertices {
        v.write_to(&mut out);
    }
    out
}

/// Points drawn as squares of one size in pixels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointBatch {
    pub size_px: f32,
    pub points: Vec<Vertex>,
}

/// Which parts of a frame are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layers {
    /// The lifted point cloud.
    pub cloud: bool,
    /// Lifted patch tokens, coloured by feature norm.
    pub tokens: bool,
    /// The 400 anchors.
    pub anchors: bool,
    /// Anchor trajectories, coloured by future step.
    pub trajectories: bool,
    /// The predicted action chunk.
    pub actions: bool,
    /// What the demonstrator did next.
    pub recorded: bool,
    /// The posed robot.
    pub robot: bool,
    /// A 10 cm grid on the table plane z = 0.
    pub grid: bool,
    /// Camera frustums.
    pub frustums: bool,
    /// End-effector axes.
    pub ee_axes: bool,
}

impl Default for Layers {
    fn default() -> Self {
        Self {
            cloud: true,
            tokens: true,
            anchors: true,
            trajectories: true,
            actions: true,
            recorded: true,
            robot: true,
            grid: true,
            frustums: true,
            ee_axes: true,
        }
    }
}

impl Layers {
    /// Every layer with its label, for toggles.
    pub fn entries(&mut self) -> [(&'static str, &mut bool); 10] {
        [
            ("point cloud", &mut self.cloud),
            ("patch tokens", &mut self.tokens),
            ("anchors", &mut self.anchors),
            ("trajectories", &mut self.trajectories),
            ("predicted actions", &mut self.actions),
            ("recorded actions", &mut self.recorded),
            ("robot", &mut self.robot),
            ("table grid", &mut self.grid),
            ("camera frustums", &mut self.frustums),
            ("end-effector axes", &mut self.ee_axes),
        ]
    }
}

/// Colour of the predicted action chunk.
pub const PREDICTED_COLOR: [u8; 3] = [255, 80, 220];
/// Colour of the chunks sampled with other flow-noise seeds.
pub const RESAMPLED_COLOR: [u8; 3] = [150, 110, 255];
/// Colour of the chunk and trajectories asked with another instruction.
pub const OTHER_INSTRUCTION_COLOR: [u8; 3] = [60, 200, 255];
/// Colour of the chunk and trajectories of a second checkpoint.
pub const SECOND_CHECKPOINT_COLOR: [u8; 3] = [255, 160, 40];
/// Colour of the recorded (demonstrated) future.
pub const RECORDED_COLOR: [u8; 3] = [60, 230, 90];
/// Colour of the anchors.
pub const ANCHOR_COLOR: [u8; 3] = [255, 255, 255];
const GRID_COLOR: [u8; 3] = [90, 94, 102];
const FRUSTUM_COLOR: [u8; 3] = [240, 200, 60];
/// Direction towards the light of the robot's flat shading (world frame).
const LIGHT_DIR: [f64; 3] = [0.4, 0.3, 0.87];
/// Circle segments of tessellated cylinders and spheres.
const SEGMENTS: u32 = 16;

/// Colour of future step `k` of `horizon` on a trajectory: turbo from blue (now) to red.
pub fn future_color(k: usize, horizon: usize) -> [u8; 3] {
    turbo(k as f64 / horizon.max(1) as f64)
}

/// Everything one frame draws.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scene3d {
    /// Shaded triangles, three vertices each.
    pub triangles: Vec<Vertex>,
    /// Line segments, two vertices each.
    pub lines: Vec<Vertex>,
    /// Point batches (cloud, tokens, anchors), drawn in order.
    pub points: Vec<PointBatch>,
}

impl Scene3d {
    /// Builds the primitives of the visible `layers` of `frame`.
    pub fn from_frame(frame: &DebugFrame, layers: &Layers) -> Self {
        let mut s = Self::default();
        if layers.grid {
            s.add_grid(frame);
        }
        if layers.robot {
            for arm in &frame.arms {
                for (link, pose) in arm.model.links.iter().zip(&arm.link_poses) {
                    for v in &link.visuals {
                        s.add_shape(&v.shape, &(pose * v.origin), v.color);
                    }
                }
            }
        }
        if layers.ee_axes {
            for arm in &frame.arms {
                s.add_axes(&arm.ee_pose, 0.06);
            }
        }
        if layers.frustums {
            for c in &frame.cameras {
                s.add_frustum(c);
            }
        }
        if layers.cloud {
            s.points.push(PointBatch {
                size_px: 2.0,
                points: frame
                    .cloud
                    .positions
                    .iter()
                    .zip(&frame.cloud.colors)
                    .map(|(p, c)| Vertex {
                        position: *p,
                        color: [c[0], c[1], c[2], 255],
                    })
                    .collect(),
            });
        }
        if layers.recorded {
            for path in &frame.recorded_future {
                s.add_ee_path(path, RECORDED_COLOR);
            }
        }
        if let Some(p) = &frame.prediction {
            if layers.tokens && !p.tokens.is_empty() {
                let max = p.token_norms.iter().copied().fold(0f32, f32::max).max(1e-6);
                let points = p
                    .tokens
                    .iter()
                    .enumerate()
                    .map(|(i, t)| Vertex {
                        position: *t,
                        color: rgba(turbo(
                            p.token_norms.get(i).copied().unwrap_or(0.0) as f64 / max as f64,
                        )),
                    })
                    .collect();
                s.points.push(PointBatch {
                    size_px: 5.0,
                    points,
                });
            }
            if layers.trajectories {
                for traj in &p.trajectories {
                    let horizon = traj.len().saturating_sub(1);
                    for (k, w) in traj.windows(2).enumerate() {
                        // Each segment takes the colour of the step it leads to.
                        let c = rgba(future_color(k + 1, horizon));
                        s.lines.push(Vertex {
                            position: w[0],
                            color: c,
                        });
                        s.lines.push(Vertex {
                            position: w[1],
                            color: c,
                        });
                    }
                }
            }
            if layers.anchors {
                let points = p
                    .anchors
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| p.anchor_valid.get(*i).copied().unwrap_or(true))
                    .map(|(_, a)| Vertex {
                        position: *a,
                        color: rgba(ANCHOR_COLOR),
                    })
                    .collect();
                s.points.push(PointBatch {
                    size_px: 4.0,
                    points,
                });
            }
            if layers.actions {
                for path in &p.actions {
                    s.add_ee_path(path, PREDICTED_COLOR);
                }
            }
        }
        for a in &frame.alternatives {
            let color = match (&a.instruction, &a.checkpoint) {
                (_, Some(_)) => SECOND_CHECKPOINT_COLOR,
                (Some(_), None) => OTHER_INSTRUCTION_COLOR,
                (None, None) => RESAMPLED_COLOR,
            };
            // Another seed's 400 trajectories would bury the first; another instruction's
            // or checkpoint's are the point of asking.
            let resampled = a.instruction.is_none() && a.checkpoint.is_none();
            if layers.trajectories && !resampled {
                for traj in &a.prediction.trajectories {
                    for w in traj.windows(2) {
                        s.lines.push(Vertex {
                            position: w[0],
                            color: rgba(color),
                        });
                        s.lines.push(Vertex {
                            position: w[1],
                            color: rgba(color),
                        });
                    }
                }
            }
            if layers.actions {
                for path in &a.prediction.actions {
                    s.add_ee_path(path, color);
                }
            }
        }
        s
    }

    fn line(&mut self, a: &Point3<f64>, b: &Point3<f64>, color: [u8; 3]) {
        self.lines.push(Vertex::new(a, color));
        self.lines.push(Vertex::new(b, color));
    }

    /// The table plane z = 0 as a 10 cm grid over the cloud's footprint (at least 1.2 m
    /// around the first arm's base, at most 4 m wide).
    fn add_grid(&mut self, frame: &DebugFrame) {
        let (mut lo, mut hi) = ([-0.3f64, -0.6], [0.9f64, 0.6]);
        for p in &frame.cloud.positions {
            for i in 0..2 {
                lo[i] = lo[i].min(p[i] as f64).max(-2.0);
                hi[i] = hi[i].max(p[i] as f64).min(2.0);
            }
        }
        let step = 0.1;
        let (x0, x1) = ((lo[0] / step).floor() as i32, (hi[0] / step).ceil() as i32);
        let (y0, y1) = ((lo[1] / step).floor() as i32, (hi[1] / step).ceil() as i32);
        let at = |i: i32| i as f64 * step;
        for i in x0..=x1 {
            let x = at(i);
            self.line(
                &Point3::new(x, at(y0), 0.0),
                &Point3::new(x, at(y1), 0.0),
                GRID_COLOR,
            );
        }
        for j in y0..=y1 {
            let y = at(j);
            self.line(
                &Point3::new(at(x0), y, 0.0),
                &Point3::new(at(x1), y, 0.0),
                GRID_COLOR,
            );
        }
    }

    /// x red, y green, z blue axes of `pose`, `length` metres long.
    fn add_axes(&mut self, pose: &Isometry3<f64>, length: f64) {
        let o = Point3::from(pose.translation.vector);
        for (axis, color) in [
            (Vector3::x(), [255, 40, 40]),
            (Vector3::y(), [40, 255, 40]),
            (Vector3::z(), [60, 90, 255]),
        ] {
            self.line(&o, &(o + pose.rotation * axis * length), color);
        }
    }

    /// An end-effector path as a polyline with small axes at every step.
    fn add_ee_path(&mut self, path: &[EePathStep], color: [u8; 3]) {
        for w in path.windows(2) {
            let (a, b) = (&w[0].pose.translation.vector, &w[1].pose.translation.vector);
            self.line(&Point3::from(*a), &Point3::from(*b), color);
        }
        for step in path {
            self.add_axes(&step.pose, 0.02);
        }
    }

    /// A camera's frustum out to 10 cm (or its nearest valid depth, whichever is larger).
    fn add_frustum(&mut self, c: &crate::debug_frame::CameraFrame) {
        let k = &c.intrinsics;
        let z = k.depth_min.max(0.1);
        let (w, h) = (k.width as f64, k.height as f64);
        let corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
            .map(|(u, v)| c.t_world_cam * k.unproject(u - 0.5, v - 0.5, z));
        let apex = c.t_world_cam * Point3::origin();
        for i in 0..4 {
            self.line(&apex, &corners[i], FRUSTUM_COLOR);
            self.line(&corners[i], &corners[(i + 1) % 4], FRUSTUM_COLOR);
        }
    }

    /// A robot visual tessellated and flat-shaded with a fixed light.
    fn add_shape(&mut self, shape: &Shape, t_world_visual: &Isometry3<f64>, color: [u8; 3]) {
        let mesh = match *shape {
            Shape::Box { half_extents } => Mesh::cuboid(half_extents),
            Shape::Cylinder { radius, length } => Mesh::cylinder(radius, length / 2.0, SEGMENTS),
            Shape::Sphere { radius } => Mesh::sphere(radius, SEGMENTS),
        };
        // Degenerate visuals (zero size) have no surface to draw.
        let Ok(mesh) = mesh else { return };
        let light = Vector3::from(LIGHT_DIR).normalize();
        for (tri, n) in mesh.triangles().iter().zip(mesh.face_normals()) {
            let lit = 0.45 + 0.55 * (t_world_visual.rotation * n).dot(&light).max(0.0);
            let shaded = color.map(|c| (c as f64 * lit).round().min(255.0) as u8);
            for &i in tri {
                let p = t_world_visual * mesh.positions()[i as usize];
                self.triangles.push(Vertex::new(&p, shaded));
            }
        }
    }
}

fn rgba(c: [u8; 3]) -> [u8; 4] {
    [c[0], c[1], c[2], 255]
}
