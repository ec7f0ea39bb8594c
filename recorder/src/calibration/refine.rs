//! Calibration refinement: a camera's mount (`T_base_cam` of a static camera, `T_ee_cam` of a
//! wrist camera) moved to where the rendered table and follower best match the measured depth
//! over many recorded frames.
//!
//! The cost is fixed to the pixels with measured depth: each contributes the Huber loss (5 mm)
//! of `|measured − rendered|`, capped at 50 mm where the station renders nothing or something
//! stands in front of it (objects), so the pixel set does not change with the pose and
//! outliers weigh a constant. The six pose parameters (a translation and a rotation vector in
//! the camera's own frame, applied to the starting mount) are searched with Nelder–Mead, from a
//! simplex of 1 cm and 1°, each cost evaluation rendering every frame; the search stops when
//! the simplex is below 0.05 mm and 0.005° or after `max_evaluations`. Rendering is the CPU
//! rasteriser's; no derivative of it is needed.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::{CalibrationError, RecordedFrame, Residuals, StationRenderer, t_base_cam};
use crate::station::frame::DEPTH_INVALID;
use crate::station::{CameraMount, StationConfig};

/// Huber width of the per-pixel cost, mm.
const HUBER_MM: f64 = 5.0;
/// Cap of a pixel's residual, mm (nothing rendered there, or an object in front).
const CAP_MM: f64 = 50.0;

/// What a refinement did.
#[derive(Clone, Debug)]
pub struct Refinement {
    /// Camera name.
    pub camera: String,
    /// The mount found.
    pub mount: CameraMount,
    /// `T_old_new`: the correction applied to the starting mount, in the camera's frame.
    pub correction: Isometry3<f64>,
    /// Residuals over the frames before and after.
    pub before: Residuals,
    pub after: Residuals,
    /// Cost evaluations made (each renders every frame).
    pub evaluations: usize,
    /// Whether the search came to rest (the simplex shrank below its tolerance) rather than
    /// running out of evaluations.
    pub converged: bool,
    /// The combination of motions the frames pin down least, when they do not pin it down:
    /// `(tx, ty, tz` in mm, `rx, ry, rz` in degrees, camera frame`)` of a move of about 5 mm
    /// and 0.5° that raises the cost by under 2 % (from the cost's numeric Hessian at the
    /// result). Depth cannot see a camera slide parallel to a plane it mostly sees, nor a
    /// slide traded against a turn: record the arm and objects over more of the scene (a wrist
    /// camera: the calibration sweep, [`crate::devices::leader::SweepLeader`]).
    pub weakest: Option<[f64; 6]>,
}

fn offset(p: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
    )
}

fn with_mount(mount: &CameraMount, off: &Isometry3<f64>) -> CameraMount {
    match mount {
        CameraMount::Base(t) => CameraMount::Base(t * off),
        CameraMount::Wrist { arm, t_ee_cam } => CameraMount::Wrist {
            arm: *arm,
            t_ee_cam: t_ee_cam * off,
        },
    }
}

fn huber(d: f64) -> f64 {
    if d <= HUBER_MM {
        0.5 * d * d
    } else {
        HUBER_MM * (d - 0.5 * HUBER_MM)
    }
}

/// Renders `frames` of `camera` with the station as given: the mean capped Huber cost, and
/// the residuals added to `residuals` when asked (only before and after the search: they hold
/// every pixel).
fn evaluate(
    renderer: &mut StationRenderer,
    station: &StationConfig,
    camera: usize,
    frames: &[&RecordedFrame],
    mut residuals: Option<&mut Residuals>,
) -> Result<f64, CalibrationError> {
    let (mut cost, mut n) = (0.0, 0usize);
    for f in frames {
        let t = t_base_cam(station, camera, &f.joints)?;
        let rendered = renderer.render(station, &f.joints, camera, &t)?;
        for (&m, &r) in f.depth_mm.iter().zip(&rendered.depth_mm) {
            if m == DEPTH_INVALID {
                continue;
            }
            let d = if r == DEPTH_INVALID {
                CAP_MM
            } else {
                (f64::from(m) - f64::from(r)).abs().min(CAP_MM)
            };
            cost += huber(d);
            n += 1;
        }
        if let Some(res) = residuals.as_deref_mut() {
            res.add(&rendered, &f.depth_mm);
        }
    }
    Ok(cost / n.max(1) as f64)
}

/// Refines camera `camera`'s mount in `station` on `frames` (those of other cameras are
/// ignored), starting from the station's mount.
pub fn refine_camera(
    station: &StationConfig,
    frames: &[RecordedFrame],
    camera: usize,
    max_evaluations: usize,
) -> Result<Refinement, CalibrationError> {
    let name = station.cameras[camera].name.clone();
    let frames: Vec<&RecordedFrame> = frames.iter().filter(|f| f.camera == camera).collect();
    if frames.is_empty() {
        return Err(CalibrationError::Invalid(format!(
            "camera `{name}`: no recorded frames to refine on"
        )));
    }
    let start = station.cameras[camera].mount.clone();
    let mut renderer = StationRenderer::new(station)?;
    let mut trial = station.clone();
    let mut evaluations = 0;
    let mut cost_at = |p: &[f64; 6], residuals: Option<&mut Residuals>| {
        trial.cameras[camera].mount = with_mount(&start, &offset(p));
        evaluations += 1;
        evaluate(&mut renderer, &trial, camera, &frames, residuals)
    };
    let mut before = Residuals::default();
    cost_at(&[0.0; 6], Some(&mut before))?;
    // Nelder–Mead over (tx, ty, tz, rx, ry, rz): metres and radians.
    let steps = [
        0.01,
        0.01,
        0.01,
        1f64.to_radians(),
        1f64.to_radians(),
        1f64.to_radians(),
    ];
    let mut simplex: Vec<([f64; 6], f64)> = Vec::with_capacity(7);
    let tolerance = |s: &[([f64; 6], f64)]| {
        (0..6).all(|k| {
            let (lo, hi) = s
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v.0[k]), hi.max(v.0[k]))
                });
            hi - lo < if k < 3 { 5e-5 } else { 0.005f64.to_radians() }
        })
    };
    // Nelder–Mead stalls in narrow valleys: after it comes to rest, it starts again from its
    // best point with a fresh simplex, until a restart no longer lowers the cost.
    let mut converged;
    let budget = max_evaluations.max(8);
    let mut used = 0;
    let mut origin = [0.0; 6];
    let mut origin_cost = f64::INFINITY;
    'restarts: loop {
        simplex.clear();
        for i in 0..7 {
            let mut p = origin;
            if i > 0 {
                p[i - 1] += steps[i - 1];
            }
            simplex.push((p, cost_at(&p, None)?));
            used += 1;
        }
        converged = false;
        while used < budget {
            simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
            if tolerance(&simplex) {
                converged = true;
                break;
            }
            let centroid: [f64; 6] =
                std::array::from_fn(|k| simplex[..6].iter().map(|v| v.0[k]).sum::<f64>() / 6.0);
            let along = |t: f64| -> [f64; 6] {
                std::array::from_fn(|k| centroid[k] + t * (simplex[6].0[k] - centroid[k]))
            };
            let reflected = along(-1.0);
            let fr = cost_at(&reflected, None)?;
            used += 1;
            if fr < simplex[0].1 {
                let expanded = along(-2.0);
                let fe = cost_at(&expanded, None)?;
                used += 1;
                simplex[6] = if fe < fr {
                    (expanded, fe)
                } else {
                    (reflected, fr)
                };
            } else if fr < simplex[5].1 {
                simplex[6] = (reflected, fr);
            } else {
                let contracted = if fr < simplex[6].1 {
                    along(-0.5)
                } else {
                    along(0.5)
                };
                let fc = cost_at(&contracted, None)?;
                used += 1;
                if fc < simplex[6].1.min(fr) {
                    simplex[6] = (contracted, fc);
                } else {
                    // Shrink towards the best vertex.
                    let best = simplex[0].0;
                    for v in simplex.iter_mut().skip(1) {
                        let p: [f64; 6] =
                            std::array::from_fn(|k| best[k] + 0.5 * (v.0[k] - best[k]));
                        *v = (p, cost_at(&p, None)?);
                        used += 1;
                    }
                }
            }
        }
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        if !converged || simplex[0].1 >= origin_cost - 1e-9 {
            break 'restarts;
        }
        (origin, origin_cost) = simplex[0];
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (best, best_cost) = simplex[0];
    // The cost's Hessian at the result, in units of 5 mm and 0.5° (central differences of
    // 2 mm and 0.2°): its flattest eigenvector is the least determined move.
    let unit = [
        0.005,
        0.005,
        0.005,
        0.5f64.to_radians(),
        0.5f64.to_radians(),
        0.5f64.to_radians(),
    ];
    let h = 0.4;
    let mut at = |d: &[(usize, f64)]| -> Result<f64, CalibrationError> {
        let mut p = best;
        for &(k, x) in d {
            p[k] += x * unit[k];
        }
        cost_at(&p, None)
    };
    let mut hess = nalgebra::Matrix6::<f64>::zeros();
    for i in 0..6 {
        hess[(i, i)] = (at(&[(i, h)])? - 2.0 * best_cost + at(&[(i, -h)])?) / (h * h);
        for j in 0..i {
            let v = (at(&[(i, h), (j, h)])? - at(&[(i, h), (j, -h)])? - at(&[(i, -h), (j, h)])?
                + at(&[(i, -h), (j, -h)])?)
                / (4.0 * h * h);
            hess[(i, j)] = v;
            hess[(j, i)] = v;
        }
    }
    let eig = nalgebra::SymmetricEigen::new(hess);
    let (k, lambda) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(k, l)| (k, *l))
        .unwrap_or((0, 0.0));
    let weakest = (0.5 * lambda < 0.02 * best_cost.max(1.0)).then(|| {
        let v = eig.eigenvectors.column(k);
        std::array::from_fn(|i| {
            if i < 3 {
                v[i] * unit[i] * 1000.0
            } else {
                (v[i] * unit[i]).to_degrees()
            }
        })
    });
    let mut after = Residuals::default();
    cost_at(&best, Some(&mut after))?;
    let correction = offset(&best);
    Ok(Refinement {
        camera: name,
        mount: with_mount(&start, &correction),
        correction,
        before,
        after,
        evaluations,
        converged,
        weakest,
    })
}
