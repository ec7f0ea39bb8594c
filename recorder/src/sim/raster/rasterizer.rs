//! The CPU rasteriser: renders posed meshes into an [`RgbdFrame`] (colour, depth in mm, body
//! id) for a pinhole camera. Single-threaded and deterministic: the same items, camera and
//! settings give byte-identical frames.

use nalgebra::{Isometry3, Point3, Vector3};

use super::clip::{Plane, clip_polygon};
use super::fill::{DepthPlane, Fragment, SUBPIXEL, Target, fill_triangle};
use super::items::{RenderError, RenderItem, RenderSettings};
use crate::station::frame::{BODY_NONE, DEPTH_INVALID, RgbdFrame};
use crate::station::pinhole::CameraIntrinsics;

/// Pixels of guard band around the image inside which triangles are rasterised unclipped.
const GUARD_PX: f64 = 4096.0;
/// Largest image side accepted (keeps fixed-point edge functions far from overflow).
const MAX_SIDE: u32 = 16384;

/// Renders lists of [`RenderItem`]s; keeps its working buffers between frames.
#[derive(Clone, Debug)]
pub struct Rasterizer {
    settings: RenderSettings,
    light: Vector3<f64>,
    inv_depth: Vec<f32>,
    cam_points: Vec<CamVertex>,
    poly: Vec<Point3<f64>>,
    scratch: Vec<Point3<f64>>,
    /// Items sorted near to far (camera depth of the bounds centre, then index).
    order: Vec<(f64, usize)>,
}

/// A mesh vertex in the camera frame with its clip codes and, when inside the guard band
/// (`clip == 0`), its fixed-point projection and inverse depth.
#[derive(Clone, Copy, Debug)]
struct CamVertex {
    p: Point3<f64>,
    clip: u32,
    image: u32,
    xy: [i64; 2],
    iz: f64,
}

/// Per-frame camera constants.
struct View {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    near: f64,
    /// Image sides as half-spaces through the camera centre at the outer pixel edges.
    image_planes: [Plane; 4],
    /// Near plane then the four guard-band planes.
    clip_planes: [Plane; 5],
}

impl View {
    fn new(k: &CameraIntrinsics, near: f64) -> Self {
        let (w, h) = (k.width as f64, k.height as f64);
        let sides = |margin: f64| {
            [
                // u ≥ -0.5 - margin  ⇔  fx x + (cx + 0.5 + margin) z ≥ 0
                Plane {
                    normal: Vector3::new(k.fx, 0.0, k.cx + 0.5 + margin),
                    offset: 0.0,
                },
                // u ≤ w - 0.5 + margin
                Plane {
                    normal: Vector3::new(-k.fx, 0.0, w - 0.5 + margin - k.cx),
                    offset: 0.0,
                },
                Plane {
                    normal: Vector3::new(0.0, k.fy, k.cy + 0.5 + margin),
                    offset: 0.0,
                },
                Plane {
                    normal: Vector3::new(0.0, -k.fy, h - 0.5 + margin - k.cy),
                    offset: 0.0,
                },
            ]
        };
        let guard = sides(GUARD_PX);
        let near_plane = Plane {
            normal: Vector3::z(),
            offset: -near,
        };
        Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            near,
            image_planes: sides(0.0),
            clip_planes: [near_plane, guard[0], guard[1], guard[2], guard[3]],
        }
    }

    /// Bit k set when `p` is outside clip plane k.
    fn clip_code(&self, p: &Point3<f64>) -> u32 {
        let mut code = 0;
        for (k, plane) in self.clip_planes.iter().enumerate() {
            if plane.eval(p) < 0.0 {
                code |= 1 << k;
            }
        }
        code
    }

    /// Bit k set when `p` is outside image side k (bit 4: in front of the near plane).
    fn image_code(&self, p: &Point3<f64>) -> u32 {
        let mut code = u32::from(p.z < self.near) << 4;
        for (k, plane) in self.image_planes.iter().enumerate() {
            if plane.eval(p) < 0.0 {
                code |= 1 << k;
            }
        }
        code
    }

    /// Fixed-point pixel coordinates of a point with `z ≥ near`.
    fn project_fixed(&self, p: &Point3<f64>) -> [i64; 2] {
        let s = SUBPIXEL as f64;
        [
            ((self.fx * p.x / p.z + self.cx) * s).round() as i64,
            ((self.fy * p.y / p.z + self.cy) * s).round() as i64,
        ]
    }

    /// Whether a sphere (camera frame) can touch the visible frustum.
    fn sphere_visible(&self, center: &Point3<f64>, radius: f64) -> bool {
        if center.z + radius < self.near {
            return false;
        }
        self.image_planes
            .iter()
            .all(|pl| pl.eval(center) >= -radius * pl.normal.norm())
    }
}

impl Default for Rasterizer {
    /// A rasteriser with [`RenderSettings::default`].
    fn default() -> Self {
        Self::new(RenderSettings::default()).expect("default render settings are valid")
    }
}

impl Rasterizer {
    /// A rasteriser with the given settings; fails on settings out of range.
    pub fn new(settings: RenderSettings) -> Result<Self, RenderError> {
        let light_norm = settings.light_dir_base.norm();
        if !(light_norm.is_finite() && light_norm > 0.0) {
            return Err(RenderError::BadSettings(format!(
                "light_dir_base {:?} must be finite and non-zero",
                settings.light_dir_base
            )));
        }
        if !(0.0..=1.0).contains(&settings.ambient) {
            return Err(RenderError::BadSettings(format!(
                "ambient {} must be in [0, 1]",
                settings.ambient
            )));
        }
        if !(settings.near_clip.is_finite() && settings.near_clip > 0.0) {
            return Err(RenderError::BadSettings(format!(
                "near_clip {} must be finite and > 0",
                settings.near_clip
            )));
        }
        Ok(Self {
            settings,
            light: settings.light_dir_base / light_norm,
            inv_depth: Vec::new(),
            cam_points: Vec::new(),
            poly: Vec::new(),
            scratch: Vec::new(),
            order: Vec::new(),
        })
    }

    /// The settings in use.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// Renders `items` seen by a camera with intrinsics `k` at pose `t_base_cam` (optical
    /// frame) into a new frame named `camera`, stamped `stamp_ns`. Depth is the camera-frame z
    /// in mm, rounded, 0 outside `[depth_min, depth_max]` or where no body is seen; body id 0
    /// and the background colour where no body is seen. The result does not depend on the
    /// order of `items` except between surfaces at exactly equal depth.
    pub fn render(
        &mut self,
        items: &[RenderItem<'_>],
        k: &CameraIntrinsics,
        t_base_cam: &Isometry3<f64>,
        camera: &str,
        stamp_ns: u64,
    ) -> Result<RgbdFrame, RenderError> {
        let mut frame = RgbdFrame::default();
        self.render_into(items, k, t_base_cam, camera, stamp_ns, &mut frame)?;
        Ok(frame)
    }

    /// Like [`Rasterizer::render`] but reuses `frame`'s buffers (no allocation once sized).
    /// Every field of `frame` is overwritten.
    pub fn render_into(
        &mut self,
        items: &[RenderItem<'_>],
        k: &CameraIntrinsics,
        t_base_cam: &Isometry3<f64>,
        camera: &str,
        stamp_ns: u64,
        frame: &mut RgbdFrame,
    ) -> Result<(), RenderError> {
        check_intrinsics(k, camera)?;
        check_pose(t_base_cam, camera, "T_base_cam")?;
        for item in items {
            check_pose(
                &item.t_base_body,
                camera,
                &format!("T_base_body of body {}", item.body_id),
            )?;
        }
        let n = k.pixel_count();
        let row_bytes = 3 * k.width as usize;
        frame.camera.clear();
        frame.camera.push_str(camera);
        frame.stamp_ns = stamp_ns;
        frame.width = k.width;
        frame.height = k.height;
        frame.color.resize(3 * n, 0);
        for px in frame.color[..row_bytes].chunks_exact_mut(3) {
            px.copy_from_slice(&self.settings.background);
        }
        for row in 1..k.height as usize {
            frame.color.copy_within(0..row_bytes, row * row_bytes);
        }
        frame.body_id.clear();
        frame.body_id.resize(n, BODY_NONE);
        self.inv_depth.clear();
        self.inv_depth.resize(n, 0.0);
        let view = View::new(k, self.settings.near_clip);
        let t_cam_base = t_base_cam.inverse();
        let mut target = Target {
            width: k.width as usize,
            height: k.height as usize,
            inv_depth: &mut self.inv_depth,
            color: &mut frame.color,
            body_id: &mut frame.body_id,
        };
        // Near to far, so that hidden surfaces mostly fail the depth test instead of being
        // drawn and overwritten. The order only decides exact depth ties, deterministically.
        self.order.clear();
        self.order.extend(items.iter().enumerate().map(|(i, item)| {
            let center = item.t_base_body * item.mesh.bounds().center;
            ((t_cam_base * center).z, i)
        }));
        self.order
            .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for &(_, index) in &self.order {
            let item = &items[index];
            draw_item(
                &mut target,
                &view,
                &self.settings,
                &self.light,
                &t_cam_base,
                item,
                &mut self.cam_points,
                &mut self.poly,
                &mut self.scratch,
            );
        }

        // Valid depth z ∈ [depth_min, depth_max] ⇔ 1/z ∈ [1/depth_max, 1/depth_min].
        let iz_lo = (1.0 / k.depth_max) as f32;
        let iz_hi = (1.0 / k.depth_min) as f32;
        frame.depth_mm.resize(n, DEPTH_INVALID);
        for (d, &iz) in frame.depth_mm.iter_mut().zip(&self.inv_depth) {
            let mm = (1000.0 / iz + 0.5).min(u16::MAX as f32) as u16;
            *d = if iz >= iz_lo && iz <= iz_hi {
                mm
            } else {
                DEPTH_INVALID
            };
        }
        Ok(())
    }
}

#[allow(clippy::too_many_arguments)]
fn draw_item(
    target: &mut Target<'_>,
    view: &View,
    settings: &RenderSettings,
    light: &Vector3<f64>,
    t_cam_base: &Isometry3<f64>,
    item: &RenderItem<'_>,
    cam_points: &mut Vec<CamVertex>,
    poly: &mut Vec<Point3<f64>>,
    scratch: &mut Vec<Point3<f64>>,
) {
    let mesh = item.mesh;
    let t_cam_body = t_cam_base * item.t_base_body;
    let bounds = mesh.bounds();
    if !view.sphere_visible(&(t_cam_body * bounds.center), bounds.radius) {
        return;
    }
    cam_points.clear();
    cam_points.extend(mesh.positions().iter().map(|p| {
        let p = t_cam_body * p;
        let clip = view.clip_code(&p);
        let (xy, iz) = if clip == 0 {
            (view.project_fixed(&p), 1.0 / p.z)
        } else {
            ([0, 0], 0.0)
        };
        CamVertex {
            p,
            clip,
            image: view.image_code(&p),
            xy,
            iz,
        }
    }));
    let rot_base_body = item.t_base_body.rotation;
    let two_sided = mesh.two_sided();

    for (tri, n_body) in mesh.triangles().iter().zip(mesh.face_normals()) {
        let vs = [
            &cam_points[tri[0] as usize],
            &cam_points[tri[1] as usize],
            &cam_points[tri[2] as usize],
        ];
        // Outside one image side (or all in front of the near plane): invisible.
        if vs[0].image & vs[1].image & vs[2].image != 0 {
            continue;
        }
        let p = [vs[0].p, vs[1].p, vs[2].p];
        let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
        // The plane normal · x = dist; the camera centre sees the front when dist < 0.
        let dist = normal.dot(&p[0].coords);
        if dist == 0.0 || !dist.is_finite() {
            continue;
        }
        let front = dist < 0.0;
        if !front && !two_sided {
            continue;
        }
        let n_base = rot_base_body * n_body;
        let lambert = if front { 1.0 } else { -1.0 } * n_base.dot(light);
        let intensity = settings.ambient + (1.0 - settings.ambient) * lambert.max(0.0);
        let shade = |c: u8| (c as f64 * intensity + 0.5).min(255.0) as u8;
        let frag = Fragment {
            color: [
                shade(item.color[0]),
                shade(item.color[1]),
                shade(item.color[2]),
            ],
            body_id: item.body_id,
        };
        // Exact inverse depth on the triangle's plane along the ray of pixel (u, v):
        // 1/z = (nx (u - cx) / fx + ny (v - cy) / fy + nz) / dist.
        let a = normal.x / (view.fx * dist);
        let b = normal.y / (view.fy * dist);
        let c = (normal.z - normal.x * view.cx / view.fx - normal.y * view.cy / view.fy) / dist;

        let mask = vs[0].clip | vs[1].clip | vs[2].clip;
        if mask == 0 {
            let plane = DepthPlane {
                a,
                b,
                c,
                iz_min: vs[0].iz.min(vs[1].iz).min(vs[2].iz),
                iz_max: vs[0].iz.max(vs[1].iz).max(vs[2].iz),
            };
            fill_triangle(target, [vs[0].xy, vs[1].xy, vs[2].xy], &plane, frag);
            continue;
        }
        poly.clear();
        poly.extend_from_slice(&p);
        clip_polygon(poly, scratch, &view.clip_planes, mask);
        if poly.is_empty() {
            continue;
        }
        let (mut iz_min, mut iz_max) = (f64::INFINITY, 0.0f64);
        for q in poly.iter() {
            let iz = 1.0 / q.z.max(view.near);
            iz_min = iz_min.min(iz);
            iz_max = iz_max.max(iz);
        }
        let plane = DepthPlane {
            a,
            b,
            c,
            iz_min,
            iz_max,
        };
        let first = view.project_fixed(&poly[0]);
        for i in 1..poly.len() - 1 {
            let xy = [
                first,
                view.project_fixed(&poly[i]),
                view.project_fixed(&poly[i + 1]),
            ];
            fill_triangle(target, xy, &plane, frag);
        }
    }
}

fn check_intrinsics(k: &CameraIntrinsics, camera: &str) -> Result<(), RenderError> {
    let bad = |reason: String| {
        Err(RenderError::BadIntrinsics {
            camera: camera.to_string(),
            reason,
        })
    };
    if !(k.fx.is_finite() && k.fx > 0.0 && k.fy.is_finite() && k.fy > 0.0) {
        return bad(format!(
            "fx {} and fy {} must be finite and > 0",
            k.fx, k.fy
        ));
    }
    if !(k.cx.is_finite() && k.cy.is_finite()) {
        return bad(format!("cx {} and cy {} must be finite", k.cx, k.cy));
    }
    if k.width == 0 || k.height == 0 || k.width > MAX_SIDE || k.height > MAX_SIDE {
        return bad(format!(
            "image size {}x{} must be between 1 and {MAX_SIDE} per side",
            k.width, k.height
        ));
    }
    if !(k.depth_min >= 0.0 && k.depth_max > k.depth_min && k.depth_max.is_finite()) {
        return bad(format!(
            "depth range [{}, {}] must satisfy 0 <= depth_min < depth_max < inf",
            k.depth_min, k.depth_max
        ));
    }
    Ok(())
}

fn check_pose(t: &Isometry3<f64>, camera: &str, what: &str) -> Result<(), RenderError> {
    let finite = t.translation.vector.iter().all(|x| x.is_finite())
        && t.rotation.coords.iter().all(|x| x.is_finite());
    if finite {
        Ok(())
    } else {
        Err(RenderError::NonFinitePose {
            camera: camera.to_string(),
            what: what.to_string(),
        })
    }
}
