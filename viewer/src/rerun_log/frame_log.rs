//! One [`DebugFrame`] as Rerun archetypes on the entity layout of [`super::paths`].

use std::collections::{HashMap, HashSet};

use geomvla_recorder::episode::jpeg::encode_jpeg;
use geomvla_recorder::station::arm::JOINT_NAMES;
use geomvla_recorder::station::kinematics::Shape;
use nalgebra::Isometry3;
use rerun::{RecordingStream, RecordingStreamResult};

use super::paths;
use crate::debug_frame::{ActionError, DebugFrame, EePathStep, PolicyFrame};
use crate::palette;

/// How far in front of each camera Rerun draws its image plane and frustum (metres). Its
/// default, a fraction of the scene's size, drew frusta that stretched the 3D view's bounds,
/// so the view opened zoomed out with the table a small patch in the middle.
pub const IMAGE_PLANE_DISTANCE_M: f32 = 0.1;

/// What [`FrameLogger`] writes and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameLogOptions {
    /// JPEG quality of camera images (`None` logs raw RGB).
    pub jpeg_quality: Option<u8>,
    /// Log depth images (raw u16 millimetres).
    pub depth: bool,
    /// Point radius of the lifted cloud, metres.
    pub cloud_radius: f32,
}

impl Default for FrameLogOptions {
    fn default() -> Self {
        Self {
            jpeg_quality: Some(85),
            depth: true,
            cloud_radius: 0.002,
        }
    }
}

/// Logs debug frames; remembers what it already sent (static robot geometry, unchanged
/// camera images) so that replays at the control rate do not repeat 30 Hz camera frames.
#[derive(Debug, Default)]
pub struct FrameLogger {
    options: FrameLogOptions,
    static_arms: HashSet<String>,
    image_hash: HashMap<String, u64>,
}

/// Content hash of a camera frame (FNV-1a over 64-bit words).
fn content_hash(rgb: &[u8], depth: &[u16]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut mix = |w: u64| h = (h ^ w).wrapping_mul(0x0000_0100_0000_01b3);
    for c in rgb.chunks(8) {
        let mut b = [0u8; 8];
        b[..c.len()].copy_from_slice(c);
        mix(u64::from_le_bytes(b));
    }
    for c in depth.chunks(4) {
        mix(c
            .iter()
            .enumerate()
            .fold(0u64, |w, (i, &d)| w | (d as u64) << (16 * i)));
    }
    mix(rgb.len() as u64 ^ (depth.len() as u64) << 32);
    h
}

fn transform(t: &Isometry3<f64>) -> rerun::Transform3D {
    let q = t.rotation.coords;
    rerun::Transform3D::from_translation_rotation(
        [
            t.translation.x as f32,
            t.translation.y as f32,
            t.translation.z as f32,
        ],
        rerun::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
    )
}

fn color(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

fn position(t: &Isometry3<f64>) -> [f32; 3] {
    [
        t.translation.x as f32,
        t.translation.y as f32,
        t.translation.z as f32,
    ]
}

impl FrameLogger {
    /// A logger with `options`.
    pub fn new(options: FrameLogOptions) -> Self {
        Self {
            options,
            ..Self::default()
        }
    }

    /// Logs `frame` at its `frame`/`time` timeline position.
    pub fn log(&mut self, rec: &RecordingStream, f: &DebugFrame) -> RecordingStreamResult<()> {
        rec.set_time_sequence(paths::FRAME_TIMELINE, f.frame as i64);
        rec.set_duration_secs(paths::TIME_TIMELINE, f.time_s);
        self.log_cameras(rec, f)?;
        if !f.cloud.is_empty() {
            rec.log(
                paths::POINTS,
                &rerun::Points3D::new(f.cloud.positions.iter().copied())
                    .with_colors(f.cloud.colors.iter().map(|&c| color(c)))
                    .with_radii([self.options.cloud_radius]),
            )?;
        }
        self.log_robot(rec, f)?;
        if let Some(p) = &f.prediction {
            log_prediction(rec, p)?;
            for (a, chunk) in f.arms.iter().zip(&p.actions) {
                log_ee_path(
                    rec,
                    &paths::predicted_path(&a.name),
                    &a.ee_pose,
                    chunk,
                    [255, 140, 40],
                )?;
                if let Some(first) = chunk.first() {
                    rec.log(
                        paths::gripper_scalar(&a.name, "predicted"),
                        &rerun::Scalars::single(first.gripper_open),
                    )?;
                }
            }
        }
        for (a, path) in f.arms.iter().zip(&f.recorded_future) {
            if let Some(first) = path.first() {
                log_ee_path(
                    rec,
                    &paths::recorded_path(&a.name),
                    &a.ee_pose,
                    path,
                    [90, 160, 255],
                )?;
                rec.log(
                    paths::gripper_scalar(&a.name, "recorded"),
                    &rerun::Scalars::single(first.gripper_open),
                )?;
            }
        }
        if let Some(e) = &f.action_error {
            log_action_error(rec, e)?;
        }
        Ok(())
    }

    fn log_cameras(&mut self, rec: &RecordingStream, f: &DebugFrame) -> RecordingStreamResult<()> {
        for cam in &f.cameras {
            let k = &cam.intrinsics;
            rec.log(
                paths::camera(&cam.name),
                &[
                    &transform(&cam.t_world_cam) as &dyn rerun::AsComponents,
                    &rerun::Pinhole::from_focal_length_and_resolution(
                        [k.fx as f32, k.fy as f32],
                        [k.width as f32, k.height as f32],
                    )
                    .with_principal_point([k.cx as f32, k.cy as f32])
                    .with_image_plane_distance(IMAGE_PLANE_DISTANCE_M),
                ],
            )?;
            let hash = content_hash(&cam.rgb, &cam.depth_mm);
            if self.image_hash.get(&cam.name) == Some(&hash) {
                continue;
            }
            self.image_hash.insert(cam.name.clone(), hash);
            let image_path = paths::camera_image(&cam.name);
            match self.options.jpeg_quality {
                Some(q) => match encode_jpeg(&cam.name, &cam.rgb, k.width, k.height, q) {
                    Ok(jpeg) => rec.log(
                        image_path,
                        &rerun::EncodedImage::from_file_contents(jpeg)
                            .with_media_type(rerun::MediaType::JPEG),
                    )?,
                    Err(e) => rec.log(
                        paths::LOG,
                        &rerun::TextLog::new(e).with_level(rerun::TextLogLevel::ERROR),
                    )?,
                },
                None => rec.log(
                    image_path,
                    &rerun::Image::from_rgb24(cam.rgb.clone(), [k.width, k.height]),
                )?,
            }
            if self.options.depth {
                let bytes: Vec<u8> = cam.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect();
                rec.log(
                    paths::camera_depth(&cam.name),
                    &rerun::DepthImage::from_gray16(bytes, [k.width, k.height])
                        .with_meter(1000.0)
                        .with_depth_range([k.depth_min * 1000.0, k.depth_max * 1000.0]),
                )?;
            }
        }
        Ok(())
    }

    fn log_robot(&mut self, rec: &RecordingStream, f: &DebugFrame) -> RecordingStreamResult<()> {
        for a in &f.arms {
            if self.static_arms.insert(a.name.clone()) {
                rec.log_static(paths::arm(&a.name), &transform(&a.t_world_base))?;
                for link in &a.model.links {
                    for (k, v) in link.visuals.iter().enumerate() {
                        let path = paths::link_visual(&a.name, &link.name, k);
                        let c = color(v.color);
                        let shape: Box<dyn rerun::AsComponents> = match v.shape {
                            Shape::Box { half_extents: h } => Box::new(
                                rerun::Boxes3D::from_half_sizes([[
                                    h.x as f32, h.y as f32, h.z as f32,
                                ]])
                                .with_colors([c])
                                .with_fill_mode(rerun::FillMode::Solid),
                            ),
                            Shape::Cylinder { radius, length } => Box::new(
                                rerun::Cylinders3D::from_lengths_and_radii(
                                    [length as f32],
                                    [radius as f32],
                                )
                                .with_colors([c])
                                .with_fill_mode(rerun::FillMode::Solid),
                            ),
                            Shape::Sphere { radius } => Box::new(
                                rerun::Ellipsoids3D::from_radii([radius as f32])
                                    .with_colors([c])
                                    .with_fill_mode(rerun::FillMode::Solid),
                            ),
                        };
                        rec.log_static(
                            path,
                            &[&transform(&v.origin) as &dyn rerun::AsComponents, &*shape],
                        )?;
                    }
                }
            }
            let t_base_world = a.t_world_base.inverse();
            for (link, pose) in a.model.links.iter().zip(&a.link_poses) {
                rec.log(
                    paths::link(&a.name, &link.name),
                    &transform(&(t_base_world * pose)),
                )?;
            }
            for (name, q) in JOINT_NAMES.iter().zip(a.joints) {
                rec.log(
                    paths::joint_scalar(&a.name, name),
                    &rerun::Scalars::single(q),
                )?;
            }
        }
        Ok(())
    }
}

/// Anchors, trajectories, tokens and timings of one query.
fn log_prediction(rec: &RecordingStream, p: &PolicyFrame) -> RecordingStreamResult<()> {
    rec.log(
        paths::ANCHORS,
        &rerun::Points3D::new(p.anchors.iter().copied())
            .with_colors(
                p.anchor_valid
                    .iter()
                    .map(|&v| color(if v { [255, 255, 255] } else { [120, 120, 120] })),
            )
            .with_radii([0.004]),
    )?;
    for w in &p.warnings {
        rec.log(
            paths::LOG,
            &rerun::TextLog::new(w.as_str()).with_level(rerun::TextLogLevel::WARN),
        )?;
    }
    // Anchors without valid depth have no trajectory (an empty entry).
    let strips: Vec<&Vec<[f32; 3]>> = p.trajectories.iter().filter(|t| t.len() > 1).collect();
    if !strips.is_empty() {
        let h = strips[0].len().saturating_sub(1);
        rec.log(
            paths::TRAJECTORIES,
            &rerun::LineStrips3D::new(strips.iter().map(|t| t.to_vec()))
                .with_colors(strips.iter().map(|t| {
                    // A strip's colour says how far its anchor is predicted to move.
                    let motion = match (t.first(), t.last()) {
                        (Some(a), Some(b)) => {
                            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                                .sqrt()
                        }
                        _ => 0.0,
                    };
                    color(palette::viridis(motion / 0.1))
                }))
                .with_radii([0.0015]),
        )?;
        let (mut pts, mut cols) = (Vec::new(), Vec::new());
        for t in &strips {
            for (k, q) in t.iter().enumerate().skip(1) {
                pts.push(*q);
                cols.push(color(palette::future_step(k, h)));
            }
        }
        rec.log(
            paths::TRAJECTORY_POINTS,
            &rerun::Points3D::new(pts)
                .with_colors(cols)
                .with_radii([0.0025]),
        )?;
    }
    if !p.tokens.is_empty() {
        let max = p.token_norms.iter().cloned().fold(f32::EPSILON, f32::max);
        rec.log(
            paths::TOKENS,
            &rerun::Points3D::new(p.tokens.iter().copied())
                .with_colors(
                    p.token_norms
                        .iter()
                        .map(|n| color(palette::viridis(n / max))),
                )
                .with_radii([0.006]),
        )?;
    }
    let t = &p.timings;
    for (stage, ms) in [
        ("vlm", t.vlm_ms),
        ("trajectory", t.trajectory_ms),
        ("action", t.action_ms),
        ("display", t.display_ms),
        ("total", t.total_ms),
    ] {
        rec.log(paths::timing_scalar(stage), &rerun::Scalars::single(ms))?;
    }
    Ok(())
}

/// An end-effector path from `start` through `path`: a line strip, the poses as points
/// coloured by gripper openness, and each pose's x/y/z axes as short arrows.
fn log_ee_path(
    rec: &RecordingStream,
    entity: &str,
    start: &Isometry3<f64>,
    path: &[EePathStep],
    line: [u8; 3],
) -> RecordingStreamResult<()> {
    let strip: Vec<[f32; 3]> = std::iter::once(position(start))
        .chain(path.iter().map(|s| position(&s.pose)))
        .collect();
    rec.log(
        entity,
        &rerun::LineStrips3D::new([strip])
            .with_colors([color(line)])
            .with_radii([0.002]),
    )?;
    rec.log(
        format!("{entity}/poses"),
        &rerun::Points3D::new(path.iter().map(|s| position(&s.pose)))
            .with_colors(path.iter().map(|s| color(palette::gripper(s.gripper_open))))
            .with_radii([0.005]),
    )?;
    const AXIS: f64 = 0.03;
    let (mut origins, mut vectors, mut colors) = (Vec::new(), Vec::new(), Vec::new());
    for s in path {
        let r = s.pose.rotation.to_rotation_matrix();
        for (axis, c) in [[255, 60, 60], [60, 255, 60], [60, 60, 255]]
            .iter()
            .enumerate()
        {
            let v = r.matrix().column(axis) * AXIS;
            origins.push(position(&s.pose));
            vectors.push([v.x as f32, v.y as f32, v.z as f32]);
            colors.push(color(*c));
        }
    }
    rec.log(
        format!("{entity}/axes"),
        &rerun::Arrows3D::from_vectors(vectors)
            .with_origins(origins)
            .with_colors(colors),
    )
}

fn log_action_error(rec: &RecordingStream, e: &ActionError) -> RecordingStreamResult<()> {
    for (kind, v) in [
        ("translation_mm", e.translation_m * 1e3),
        ("rotation_deg", e.rotation_deg),
        ("gripper", e.gripper),
    ] {
        rec.log(paths::error_scalar(kind), &rerun::Scalars::single(v))?;
    }
    Ok(())
}
