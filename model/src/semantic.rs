//! Patch semantics: what each scene token's patch shows, as a training target for Florence-2.
//!
//! Not in the paper. The paper's Florence-2 is pretrained, so its patch tokens already tell
//! a block from the table; the weights this project can train from are random, and a random
//! tower's tokens barely do. The simulator records a body id per pixel, so every patch of a
//! simulated view has an exact answer to "what is here": the fraction of its pixels showing
//! nothing, the table, an arm, or each task object. [`SemanticHead`] reads the patch tokens
//! the policy lifts (Florence-2's encoder output, the same tokens the action denoiser
//! attends to) and [`semantic_loss`] is a soft cross-entropy against those fractions, so the
//! training that minimises it (`geomvla train --stage semantic`) shapes the tokens to name the
//! objects in them.
//!
//! Classes ([`SEMANTIC_CLASSES`] of them): 0 nothing (background), 1 the table, 2 any arm link,
//! then one class per task object in the layout's order (object 0, the first the task names,
//! is class 3), the last object class shared by every later object.
//!
//! A second, optional target ([`geometry`]) asks the same tokens for each object's heading in
//! the image and the offset from a cell to the object's centre.

pub mod geometry;

use std::collections::HashMap;

use candle_core::{D, Device, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::layers::Linear;

/// Classes of a patch: nothing, table, arm, and [`OBJECT_CLASSES`] object classes.
pub const SEMANTIC_CLASSES: usize = FIRST_OBJECT_CLASS + OBJECT_CLASSES;
/// Index of the first object class (object 0); the classes before it are nothing, table, arm.
pub const FIRST_OBJECT_CLASS: usize = 3;
/// Task objects with a class of their own (the last one is shared by every later object).
pub const OBJECT_CLASSES: usize = 5;
/// Extra weight of a cell per unit of its area showing task objects: a block covers a few
/// cells of a view, the table and background most of them.
pub const OBJECT_WEIGHT: f64 = 9.0;

/// What one pixel shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PatchClass {
    /// No body (background).
    Nothing,
    /// The table top.
    Table,
    /// A link of either arm.
    Arm,
    /// Task object `i` of the layout.
    Object(usize),
}

impl PatchClass {
    /// Index in `0..SEMANTIC_CLASSES`.
    pub fn index(self) -> usize {
        match self {
            PatchClass::Nothing => 0,
            PatchClass::Table => 1,
            PatchClass::Arm => 2,
            PatchClass::Object(i) => FIRST_OBJECT_CLASS + i.min(OBJECT_CLASSES - 1),
        }
    }
}

/// Per-cell class fractions of a `grid × grid` patch grid over a `width × height` class image
/// (class indices per pixel, row-major): `grid²` rows of [`SEMANTIC_CLASSES`] fractions, cells
/// row-major with the cell geometry of [`crate::lifting`] (cell `(row, col)` covers pixels
/// `[col·W/G, (col+1)·W/G) × [row·H/G, (row+1)·H/G)`). `None` when the image size is wrong or
/// a class index is out of range.
pub fn cell_fractions(
    classes: &[u8],
    width: usize,
    height: usize,
    grid: usize,
) -> Option<Vec<f32>> {
    if classes.len() != width * height || grid == 0 || width < grid || height < grid {
        return None;
    }
    let k = SEMANTIC_CLASSES;
    let mut counts = vec![0u32; grid * grid * k];
    let mut totals = vec![0u32; grid * grid];
    for y in 0..height {
        let row = y * grid / height;
        for x in 0..width {
            let c = classes[y * width + x] as usize;
            if c >= k {
                return None;
            }
            let cell = row * grid + x * grid / width;
            counts[cell * k + c] += 1;
            totals[cell] += 1;
        }
    }
    Some(
        counts
            .iter()
            .enumerate()
            .map(|(i, &n)| n as f32 / totals[i / k] as f32)
            .collect(),
    )
}

/// The semantic targets of one sample: per observation view (in the preset's order) its
/// cells' class fractions, `None` for a view without body ids (a real camera), and, where
/// the body poses are known, its cells' object geometry.
#[derive(Clone, Debug, PartialEq)]
pub struct PatchLabels {
    /// Patch grid side `G` the fractions are over.
    pub grid: usize,
    /// Per view: `G² × SEMANTIC_CLASSES` fractions ([`cell_fractions`]).
    pub views: Vec<Option<Vec<f32>>>,
    /// Per view: `G² × GEOMETRY_FIELDS` labels ([`geometry::cell_geometry`]); empty, or
    /// `None` for a view, where the episode has no body poses.
    pub geometry: Vec<Option<Vec<f32>>>,
}

impl PatchLabels {
    /// Each labelled view's fractions as a `(G², K)` tensor, with its view index.
    pub fn tensors(&self, device: &Device) -> Result<Vec<(usize, Tensor)>> {
        view_tensors(&self.views, self.grid, SEMANTIC_CLASSES, device)
    }

    /// Each view's geometry labels as a `(G², GEOMETRY_FIELDS)` tensor, with its view index.
    pub fn geometry_tensors(&self, device: &Device) -> Result<Vec<(usize, Tensor)>> {
        view_tensors(&self.geometry, self.grid, geometry::GEOMETRY_FIELDS, device)
    }
}

/// The views that have rows of `width` values per cell, as `(G², width)` tensors.
fn view_tensors(
    views: &[Option<Vec<f32>>],
    grid: usize,
    width: usize,
    device: &Device,
) -> Result<Vec<(usize, Tensor)>> {
    views
        .iter()
        .enumerate()
        .filter_map(|(v, f)| f.as_ref().map(|f| (v, f)))
        .map(|(v, f)| Ok((v, Tensor::from_slice(f, (grid * grid, width), device)?)))
        .collect()
}

/// The linear classifier over patch tokens, `semantic.*` in a checkpoint, with its linear
/// geometry regressor (`semantic.geometry.*`; checkpoints written before it have none).
/// Zero-initialised: it starts at the uniform distribution and zero geometry, the same for
/// every seed.
#[derive(Clone, Debug)]
pub struct SemanticHead {
    linear: Linear,
    geometry: Option<Linear>,
}

impl SemanticHead {
    /// A head over `hidden`-wide tokens, with the geometry regressor.
    pub fn new(hidden: usize, vb: VarBuilder) -> Result<Self> {
        let w = vb.get_with_hints((SEMANTIC_CLASSES, hidden), "weight", Init::Const(0.0))?;
        let b = vb.get_with_hints(SEMANTIC_CLASSES, "bias", Init::Const(0.0))?;
        let vb = vb.pp("geometry");
        let n = geometry::GEOMETRY_TARGETS;
        let gw = vb.get_with_hints((n, hidden), "weight", Init::Const(0.0))?;
        let gb = vb.get_with_hints(n, "bias", Init::Const(0.0))?;
        Ok(Self {
            linear: Linear::new(w, Some(b)),
            geometry: Some(Linear::new(gw, Some(gb))),
        })
    }

    /// The head in a checkpoint's tensors (`semantic.*`, `semantic.geometry.*` if present);
    /// `Ok(None)` when the checkpoint has no classifier.
    pub fn from_checkpoint(
        tensors: &HashMap<String, Tensor>,
        hidden: usize,
    ) -> Result<Option<Self>> {
        let (Some(w), Some(b)) = (tensors.get("semantic.weight"), tensors.get("semantic.bias"))
        else {
            return Ok(None);
        };
        let head = Self::from_tensors(w.clone(), b.clone(), hidden)?;
        match (
            tensors.get("semantic.geometry.weight"),
            tensors.get("semantic.geometry.bias"),
        ) {
            (Some(w), Some(b)) => head.with_geometry(w.clone(), b.clone()).map(Some),
            _ => Ok(Some(head)),
        }
    }

    /// The head of a checkpoint's `semantic.weight` `(K, hidden)` and `semantic.bias` `(K)`.
    pub fn from_tensors(weight: Tensor, bias: Tensor, hidden: usize) -> Result<Self> {
        if weight.dims() != [SEMANTIC_CLASSES, hidden] || bias.dims() != [SEMANTIC_CLASSES] {
            return Err(candle_core::Error::Msg(format!(
                "semantic classifier of shape {:?} + {:?}; the model wants [{SEMANTIC_CLASSES}, \
                 {hidden}] + [{SEMANTIC_CLASSES}]",
                weight.dims(),
                bias.dims()
            )));
        }
        Ok(Self {
            linear: Linear::new(weight, Some(bias)),
            geometry: None,
        })
    }

    /// This head with the geometry regressor `weight` `(GEOMETRY_TARGETS, hidden)`, `bias`.
    pub fn with_geometry(mut self, weight: Tensor, bias: Tensor) -> Result<Self> {
        let n = geometry::GEOMETRY_TARGETS;
        let hidden = self.linear.weight().dim(1)?;
        if weight.dims() != [n, hidden] || bias.dims() != [n] {
            return Err(candle_core::Error::Msg(format!(
                "geometry regressor of shape {:?} + {:?}; the model wants [{n}, {hidden}] + [{n}]",
                weight.dims(),
                bias.dims()
            )));
        }
        self.geometry = Some(Linear::new(weight, Some(bias)));
        Ok(self)
    }

    /// Class logits `(…, K)` of tokens `(…, hidden)`.
    pub fn logits(&self, tokens: &Tensor) -> Result<Tensor> {
        self.linear.forward(tokens)
    }

    /// Geometry predictions `(…, GEOMETRY_TARGETS)` of tokens `(…, hidden)`, if the head has
    /// the regressor.
    pub fn geometry(&self, tokens: &Tensor) -> Option<Result<Tensor>> {
        self.geometry.as_ref().map(|g| g.forward(tokens))
    }
}

/// Soft cross-entropy of `logits` `(P, K)` against class fractions `targets` `(P, K)`, each
/// cell weighted by `1 + OBJECT_WEIGHT · (its object fraction)`, normalised by the weights.
pub fn semantic_loss(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    let logp = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    let ce = (targets * logp)?.sum(D::Minus1)?.neg()?;
    let objects = targets
        .narrow(1, FIRST_OBJECT_CLASS, OBJECT_CLASSES)?
        .sum(D::Minus1)?;
    let weights = ((objects * OBJECT_WEIGHT)? + 1.0)?;
    (ce * &weights)?.sum_all()? / weights.sum_all()?.to_scalar::<f32>()? as f64
}

/// `(hits, cells)` over the cells whose largest class is a task object: how many of them the
/// logits also rank first for that class. `hits / cells` is the head's object recall.
pub fn object_hits(logits: &Tensor, targets: &Tensor) -> Result<(usize, usize)> {
    let predicted = logits.argmax(D::Minus1)?.to_vec1::<u32>()?;
    let truth = targets.argmax(D::Minus1)?.to_vec1::<u32>()?;
    Ok(predicted
        .iter()
        .zip(&truth)
        .filter(|(_, t)| **t as usize >= FIRST_OBJECT_CLASS)
        .fold((0, 0), |(hits, cells), (p, t)| {
            (hits + usize::from(p == t), cells + 1)
        }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;

    #[test]
    fn cell_fractions_count_each_cells_pixels() {
        // 4×2 image, 2×2 grid: cells are 2×1 pixels.
        let classes = [0, 1, 3, 3, 2, 2, 4, 0];
        let f = cell_fractions(&classes, 4, 2, 2).unwrap();
        let k = SEMANTIC_CLASSES;
        assert_eq!(f.len(), 4 * k);
        assert_eq!(&f[0..3], &[0.5, 0.5, 0.0]);
        assert_eq!(f[k + 3], 1.0);
        assert_eq!(f[2 * k + 2], 1.0);
        assert_eq!((f[3 * k], f[3 * k + 4]), (0.5, 0.5));
        for cell in f.chunks(k) {
            assert!((cell.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        assert!(cell_fractions(&classes, 4, 3, 2).is_none());
        assert!(cell_fractions(&[0, 1, 99, 3, 2, 2, 4, 0], 4, 2, 2).is_none());
    }

    #[test]
    fn objects_past_the_last_class_share_it() {
        assert_eq!(PatchClass::Object(0).index(), 3);
        assert_eq!(
            PatchClass::Object(OBJECT_CLASSES - 1).index(),
            SEMANTIC_CLASSES - 1
        );
        assert_eq!(PatchClass::Object(40).index(), SEMANTIC_CLASSES - 1);
    }

    #[test]
    fn the_loss_is_lowest_at_the_targets_and_weights_object_cells() -> Result<()> {
        let dev = Device::Cpu;
        let k = SEMANTIC_CLASSES;
        let mut t = vec![0f32; 2 * k];
        t[1] = 1.0; // a table cell
        t[k + 3] = 1.0; // a red-block cell
        let targets = Tensor::from_slice(&t, (2, k), &dev)?;
        let right = (targets.clone() * 20.0)?;
        let uniform = Tensor::zeros((2, k), DType::F32, &dev)?;
        let l_right = semantic_loss(&right, &targets)?.to_scalar::<f32>()?;
        let l_uniform = semantic_loss(&uniform, &targets)?.to_scalar::<f32>()?;
        assert!(l_right < 1e-6, "{l_right}");
        assert!((l_uniform - (k as f32).ln()).abs() < 1e-5, "{l_uniform}");
        // Wrong on the block cell costs the object weight more than wrong on the table cell.
        let wrong = |cell: usize| -> Result<f32> {
            let mut l: Vec<f32> = t.iter().map(|v| v * 20.0).collect();
            l[cell * k..(cell + 1) * k].fill(0.0);
            let l = Tensor::from_vec(l, (2, k), &dev)?;
            semantic_loss(&l, &targets)?.to_scalar::<f32>()
        };
        let (lb, lt) = (wrong(1)?, wrong(0)?);
        assert!(
            (lb / lt - (1.0 + OBJECT_WEIGHT as f32)).abs() < 1e-3,
            "{lb} {lt}"
        );
        assert_eq!(object_hits(&right, &targets)?, (1, 1));
        assert_eq!(object_hits(&uniform, &targets)?, (0, 1));
        Ok(())
    }
}
