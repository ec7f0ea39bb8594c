//! SpatialTrackerV2 pseudo-labels as anchor tracks, for episodes without simulator ground
//! truth (real robots).
//!
//! One `.npz` file per sample, `dir/<episode file stem>/frame_<t:06>_result.npz` ([`label_path`]),
//! holding the tracks of the front view's `G×G` anchors (row-major, as
//! `geomvla_model::lifting::lift_anchors` lists them) from front frame `t` on:
//!
//! | array | shape | meaning |
//! |---|---|---|
//! | `coords` | `(T, N, 3)` | points in the optical frame of the front camera at `t` (metres) |
//! | `visibs` | `(T, N)` or `(T, N, 1)` | visibility, visible above [`VISIBLE_MIN`] |
//! | `confs` (optional) | `(T, N)` or `(T, N, 1)` | confidence, trusted from [`CONFIDENCE_MIN`] |
//!
//! Row 0 is time `t`, row `k` future step `k` (the tracker runs on every `track_stride`-th
//! frame); `T ≥ H + 1` and `N = G²`. Other arrays (`extrinsics`, `intrinsics`, …) are ignored.
//! Arrays may be float (f16, f32, f64), integer or bool. The points are mapped into the base
//! frame with the front camera's `t_base_cam` at `t`; the increments come from consecutive rows
//! (row 0 is the tracker's own estimate of the anchor, not the lifted one).

use std::path::{Path, PathBuf};

use candle_core::DType;
use candle_core::npy::NpzTensors;
use geomvla_model::lifting::LiftedGrid;
use geomvla_model::trajectory::TrackTarget;
use nalgebra::{Isometry3, Point3};

use super::data_error;
use crate::error::ViewerError;

/// Visibility above which a tracked point counts as visible.
pub const VISIBLE_MIN: f32 = 0.5;
/// Confidence from which a tracked point is trusted.
pub const CONFIDENCE_MIN: f32 = 0.05;
/// Most elements one array may hold (a corrupt header must not allocate without bound).
const MAX_ELEMENTS: usize = 1 << 28;

/// The pseudo-label file of front frame `frame` of `episode` under `dir`.
pub fn label_path(dir: &Path, episode: &Path, frame: usize) -> PathBuf {
    let stem = episode
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    dir.join(stem).join(format!("frame_{frame:06}_result.npz"))
}

/// The first `H + 1` rows of one pseudo-label file.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerLabels {
    /// Rows kept (`H + 1`).
    pub rows: usize,
    /// Points per row (`N`).
    pub points: usize,
    /// Camera-frame points, entry `row·N + point`.
    pub coords: Vec<[f32; 3]>,
    /// Visibility, same layout.
    pub visible: Vec<bool>,
    /// Confidence, same layout, when the file has it.
    pub confidence: Option<Vec<f32>>,
}

/// Reads the labels of `points` anchors over `horizon` future steps from `path`. A missing,
/// corrupt or wrongly shaped file is an error naming it and what is wrong.
pub fn read_labels(
    path: &Path,
    points: usize,
    horizon: usize,
) -> Result<TrackerLabels, ViewerError> {
    let bad = |what: String| data_error(path, format!("SpatialTrackerV2 labels: {what}"));
    if !path.is_file() {
        return Err(bad(
            "no such file (pseudo-label tracks need one file per sample)".into(),
        ));
    }
    let npz = NpzTensors::new(path).map_err(|e| bad(format!("not a readable .npz: {e}")))?;
    let rows = horizon.saturating_add(1);
    let Array {
        dims,
        values: coords,
    } = read_array(&npz, path, "coords")?.ok_or_else(|| bad("no `coords` array".into()))?;
    if dims.len() != 3 || dims[1] != points || dims[2] != 3 || dims[0] < rows {
        return Err(bad(format!(
            "`coords` has shape {dims:?}, expected (T ≥ {rows}, {points}, 3) for {points} \
             anchors and {horizon} future steps"
        )));
    }
    let t = dims[0];
    let per_point = |name: &str, dims: &[usize]| -> Result<(), ViewerError> {
        let ok = matches!(dims, [a, b] | [a, b, 1] if *a == t && *b == points);
        if ok {
            Ok(())
        } else {
            Err(bad(format!(
                "`{name}` has shape {dims:?}, expected ({t}, {points}) or ({t}, {points}, 1)"
            )))
        }
    };
    let Array {
        dims: vdims,
        values: visibs,
    } = read_array(&npz, path, "visibs")?.ok_or_else(|| bad("no `visibs` array".into()))?;
    per_point("visibs", &vdims)?;
    let confidence = match read_array(&npz, path, "confs")? {
        Some(confs) => {
            per_point("confs", &confs.dims)?;
            Some(confs.values[..rows * points].to_vec())
        }
        None => None,
    };
    Ok(TrackerLabels {
        rows,
        points,
        coords: coords[..rows * points * 3]
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        visible: visibs[..rows * points]
            .iter()
            .map(|&v| v > VISIBLE_MIN)
            .collect(),
        confidence,
    })
}

/// Array `name` of `npz` (read from `path`); `None` when the file has no such array.
fn read_array(npz: &NpzTensors, path: &Path, name: &str) -> Result<Option<Array>, ViewerError> {
    if !npz.names().iter().any(|n| n.as_str() == name) {
        return Ok(None);
    }
    let bad = |what: String| {
        data_error(
            path,
            format!("SpatialTrackerV2 labels: array `{name}`: {what}"),
        )
    };
    let (shape, dtype) = npz
        .get_shape_and_dtype(name)
        .map_err(|e| bad(e.to_string()))?;
    let dims = shape.dims().to_vec();
    let count = dims
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .filter(|&c| c <= MAX_ELEMENTS)
        .ok_or_else(|| bad(format!("shape {dims:?} is too large")))?;
    let values = npz
        .get(name)
        .and_then(|t| {
            let t = t.ok_or_else(|| candle_core::Error::Msg("missing".into()))?;
            t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()
        })
        .map_err(|e| bad(format!("{dtype:?} data unreadable: {e}")))?;
    if values.len() != count {
        return Err(bad(format!("{} values for shape {dims:?}", values.len())));
    }
    Ok(Some(Array { dims, values }))
}

/// One array of a label file: its shape and its values as f32, row-major.
struct Array {
    dims: Vec<usize>,
    values: Vec<f32>,
}

/// The tracks of the labels' points: increments of consecutive rows mapped into the base frame
/// with `t_base_cam` (the front camera at the sample's frame). The mask is 1 where the point is
/// visible and (if the file has confidences) trusted at both rows, both points are finite, and
/// the anchor had valid depth (`anchor_valid`, as lifted).
pub fn tracker_tracks(
    labels: &TrackerLabels,
    t_base_cam: &Isometry3<f64>,
    anchor_valid: &[bool],
) -> TrackTarget {
    let n = labels.points;
    let h = labels.rows.saturating_sub(1);
    let mut increments = vec![[0.0f32; 3]; n * h];
    let mut mask = vec![0.0f32; n * h];
    let usable = |i: usize| {
        labels.visible.get(i).copied().unwrap_or(false)
            && labels
                .confidence
                .as_ref()
                .is_none_or(|c| c.get(i).is_some_and(|&c| c >= CONFIDENCE_MIN))
            && labels
                .coords
                .get(i)
                .is_some_and(|c| c.iter().all(|v| v.is_finite()))
    };
    let base = |i: usize| t_base_cam * Point3::from(labels.coords[i].map(f64::from));
    for a in 0..n {
        if !anchor_valid.get(a).copied().unwrap_or(false) {
            continue;
        }
        for k in 1..=h {
            let (prev, now) = ((k - 1) * n + a, k * n + a);
            if usable(prev) && usable(now) {
                let d = base(now) - base(prev);
                increments[a * h + k - 1] = [d.x as f32, d.y as f32, d.z as f32];
                mask[a * h + k - 1] = 1.0;
            }
        }
    }
    TrackTarget {
        anchors: n,
        horizon: h,
        increments,
        mask,
    }
}

/// The pseudo-label tracks of front frame `t` of the episode at `episode`: read from
/// [`label_path`] under `dir` and mapped with the front view's `t_base_cam`.
pub(super) fn frame_tracks(
    dir: &Path,
    episode: &Path,
    t: usize,
    anchors: &LiftedGrid,
    t_base_cam: &Isometry3<f64>,
    horizon: usize,
) -> Result<TrackTarget, ViewerError> {
    let path = label_path(dir, episode, t);
    let labels = read_labels(&path, anchors.valid.len(), horizon)?;
    Ok(tracker_tracks(&labels, t_base_cam, &anchors.valid))
}
