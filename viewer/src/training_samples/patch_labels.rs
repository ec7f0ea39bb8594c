//! The semantic targets of a sample ([`geomvla_model::semantic`]): each view's body-id image
//! (recorded by the simulated cameras) read as patch classes and counted per scene-token cell,
//! and with the recorded body poses each cell's object geometry
//! ([`geomvla_model::semantic::geometry`]).

use geomvla_model::observation::CameraView;
use geomvla_model::semantic::geometry::{NO_OBJECT, cell_geometry, object_in_image};
use geomvla_model::semantic::{PatchClass, PatchLabels, cell_fractions};
use geomvla_recorder::episode::Step;
use geomvla_recorder::sim::BodyPose;
use geomvla_recorder::sim::world::{ARM_BODY_BASE, OBJECT_BODY_BASE, TABLE_BODY_ID};

use crate::body_poses::BodyPoseTimeline;

/// What the pixel of body id `id` shows: the simulator numbers the table, then the arms' links,
/// then the layout's objects (see `geomvla_recorder::sim::world`).
pub fn patch_class(id: u16) -> PatchClass {
    if id >= OBJECT_BODY_BASE {
        PatchClass::Object((id - OBJECT_BODY_BASE) as usize)
    } else if id >= ARM_BODY_BASE {
        PatchClass::Arm
    } else if id == TABLE_BODY_ID {
        PatchClass::Table
    } else {
        PatchClass::Nothing
    }
}

/// The labels of the observation's `views` at `step` over a `grid × grid` patch grid; a view
/// whose frame has no body-id image (or one of the wrong size) gets `None`, and so does the
/// sample when no view has one. With `poses` (the episode's body poses), each labelled view
/// also gets the geometry of its cells' objects, from the poses nearest its frame's stamp
/// within `max_gap_ns` (`None` for that view without them).
pub(super) fn step_patch_labels(
    step: &Step,
    views: &[CameraView],
    grid: usize,
    poses: Option<&BodyPoseTimeline>,
    max_gap_ns: u64,
) -> Option<PatchLabels> {
    let (labels, geometry): (Vec<_>, Vec<_>) = views
        .iter()
        .map(|view| {
            let Some(f) = step
                .frames
                .iter()
                .find(|f| f.frame.camera == view.name)
                .map(|f| &f.frame)
                .filter(|f| f.body_id.len() == f.width as usize * f.height as usize)
            else {
                return (None, None);
            };
            let (w, h) = (f.width as usize, f.height as usize);
            let classes: Vec<u8> = f
                .body_id
                .iter()
                .map(|&id| patch_class(id).index() as u8)
                .collect();
            let geometry = poses
                .and_then(|p| p.nearest(f.stamp_ns, max_gap_ns))
                .and_then(|bodies| view_geometry(&f.body_id, w, h, view, bodies, grid));
            (cell_fractions(&classes, w, h, grid), geometry)
        })
        .unzip();
    labels.iter().any(Option::is_some).then_some(PatchLabels {
        grid,
        views: labels,
        geometry,
    })
}

/// The cell geometry of one view: where its task objects are in it, from `bodies` (object
/// `i` is body `OBJECT_BODY_BASE + i`), and each pixel's object from the body-id image;
/// pixels of an object without a pose count as no object.
fn view_geometry(
    body_id: &[u16],
    width: usize,
    height: usize,
    view: &CameraView,
    bodies: &[BodyPose],
    grid: usize,
) -> Option<Vec<f32>> {
    let object = |b: &BodyPose| b.id.checked_sub(OBJECT_BODY_BASE).map(usize::from);
    let n = bodies.iter().filter_map(object).max().map_or(0, |m| m + 1);
    let (mut seen, mut posed) = (vec![None; n], vec![false; n]);
    for b in bodies {
        if let Some(i) = object(b) {
            seen[i] = object_in_image(view, &b.pose);
            posed[i] = true;
        }
    }
    let objects: Vec<u16> = body_id
        .iter()
        .map(|&id| match id.checked_sub(OBJECT_BODY_BASE) {
            Some(i) if posed.get(i as usize) == Some(&true) => i,
            _ => NO_OBJECT,
        })
        .collect();
    cell_geometry(&objects, &seen, width, height, grid)
}
