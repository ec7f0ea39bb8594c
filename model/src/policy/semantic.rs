//! The semantic loss through Florence-2 ([`crate::semantic`]): the patch tokens of every view
//! the policy encodes, classified by a [`SemanticHead`] against the views' class fractions,
//! and, where the head and the labels have it, their object geometry regressed.

use candle_core::Tensor;

use super::{GeomVla, PolicyError};
use crate::observation::Observation;
use crate::semantic::geometry::{GEOMETRY_WEIGHT, GeometryErrors, views_geometry_loss};
use crate::semantic::{PatchLabels, SemanticHead, object_hits, semantic_loss};

/// The semantic loss of one sample and how often its head found the task objects.
#[derive(Clone, Debug)]
pub struct SemanticLoss {
    /// `classes + GEOMETRY_WEIGHT · geometry`.
    pub total: Tensor,
    /// [`semantic_loss`] over the labelled views' cells together.
    pub classes: Tensor,
    /// [`views_geometry_loss`] over the views with geometry labels (`None`: the head has no
    /// regressor or no view has geometry labels).
    pub geometry: Option<Tensor>,
    /// [`object_hits`] over the labelled views' cells together: `(hits, object cells)`.
    pub object_hits: (usize, usize),
    /// The regressor's errors per observation view (zero sums for a view without geometry
    /// labels, or without a regressor).
    pub geometry_errors: Vec<GeometryErrors>,
}

impl GeomVla {
    /// `head`'s class logits `(V, G², K)` of every view's patch tokens (Florence-2 over all
    /// views of `obs` with its instruction, as a policy query encodes them).
    pub fn semantic_logits(
        &self,
        obs: &Observation,
        head: &SemanticHead,
    ) -> Result<Tensor, PolicyError> {
        Ok(head.logits(&self.patch_tokens(obs)?)?)
    }

    /// The patch tokens `(V, G², hidden)` of every view of `obs`.
    fn patch_tokens(&self, obs: &Observation) -> Result<Tensor, PolicyError> {
        self.check(obs)?;
        let views: Vec<usize> = (0..obs.views.len()).collect();
        Ok(self.encode_vlm(obs, &views)?.patches)
    }

    /// Florence-2 encodes every view of `obs` with its instruction (as a policy query does);
    /// `head` classifies each labelled view's patch tokens against `labels`. Gradients reach
    /// the head and, unless the VLM is frozen, Florence-2. Labels over another patch grid, or
    /// for more views than the observation has, or with no labelled view, are refused.
    pub fn semantic_loss(
        &self,
        obs: &Observation,
        labels: &PatchLabels,
        head: &SemanticHead,
    ) -> Result<SemanticLoss, PolicyError> {
        let grid = self.florence.config().patch_grid();
        if labels.grid != grid {
            return Err(PolicyError::Target(format!(
                "patch labels over a {0}×{0} grid; the `{1}` model's patch grid is {grid}×{grid}",
                labels.grid, self.cfg.preset
            )));
        }
        if labels.views.len() != obs.views.len() {
            return Err(PolicyError::Target(format!(
                "patch labels for {} views, the observation has {}",
                labels.views.len(),
                obs.views.len()
            )));
        }
        let labelled = labels.tensors(&self.device)?;
        if labelled.is_empty() {
            return Err(PolicyError::Target(
                "no view has patch labels (body-id images)".into(),
            ));
        }
        let tokens = self.patch_tokens(obs)?;
        let all = head.logits(&tokens)?;
        let (logits, targets) = gather(&all, labelled)?;
        let classes = semantic_loss(&logits, &targets)?;
        let object_hits = object_hits(&logits, &targets)?;
        let geometry_labels = if labels.geometry.len() == obs.views.len() {
            labels.geometry_tensors(&self.device)?
        } else {
            Vec::new()
        };
        let mut geometry_errors = vec![GeometryErrors::default(); obs.views.len()];
        let geometry = match head.geometry(&tokens) {
            Some(predicted) if !geometry_labels.is_empty() => {
                let predicted = predicted?;
                let mut views = Vec::with_capacity(geometry_labels.len());
                for (v, t) in geometry_labels {
                    let p = predicted.get(v)?;
                    geometry_errors[v] = GeometryErrors::measure(&p, &t)?;
                    views.push((p, t));
                }
                Some(views_geometry_loss(&views, &self.device)?)
            }
            _ => None,
        };
        let total = match &geometry {
            Some(g) => (&classes + (g * GEOMETRY_WEIGHT)?)?,
            None => classes.clone(),
        };
        Ok(SemanticLoss {
            total,
            classes,
            geometry,
            object_hits,
            geometry_errors,
        })
    }
}

/// The rows of `all` `(V, G², n)` of the listed views, stacked, and their targets stacked.
fn gather(all: &Tensor, views: Vec<(usize, Tensor)>) -> candle_core::Result<(Tensor, Tensor)> {
    let (mut rows, mut targets) = (Vec::new(), Vec::new());
    for (v, target) in views {
        rows.push(all.get(v)?);
        targets.push(target);
    }
    Ok((Tensor::cat(&rows, 0)?, Tensor::cat(&targets, 0)?))
}
