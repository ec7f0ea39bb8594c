//! The semantic targets of a sample ([`geomvla_model::semantic`]): each view's body-id image
//! (recorded by the simulated cameras) read as patch classes and counted per scene-token cell.

use geomvla_model::semantic::{PatchClass, PatchLabels, cell_fractions};
use geomvla_recorder::episode::Step;
use geomvla_recorder::sim::world::{ARM_BODY_BASE, OBJECT_BODY_BASE, TABLE_BODY_ID};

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

/// The labels of `views` at `step` over a `grid × grid` patch grid; a view whose frame has no
/// body-id image (or one of the wrong size) gets `None`, and so does the sample when no view
/// has one.
pub(super) fn step_patch_labels(step: &Step, views: &[String], grid: usize) -> Option<PatchLabels> {
    let labels: Vec<Option<Vec<f32>>> = views
        .iter()
        .map(|name| {
            let f = &step.frames.iter().find(|f| &f.frame.camera == name)?.frame;
            let (w, h) = (f.width as usize, f.height as usize);
            if f.body_id.len() != w * h {
                return None;
            }
            let classes: Vec<u8> = f
                .body_id
                .iter()
                .map(|&id| patch_class(id).index() as u8)
                .collect();
            cell_fractions(&classes, w, h, grid)
        })
        .collect();
    labels.iter().any(Option::is_some).then_some(PatchLabels {
        grid,
        views: labels,
    })
}
