//! The semantic loss through Florence-2 ([`crate::semantic`]): the patch tokens of every view
//! the policy encodes, classified by a [`SemanticHead`] against the views' class fractions.

use candle_core::Tensor;

use super::{GeomVla, PolicyError};
use crate::observation::Observation;
use crate::semantic::{PatchLabels, SemanticHead, object_hits, semantic_loss};

/// The semantic loss of one sample and how often its head found the task objects.
#[derive(Clone, Debug)]
pub struct SemanticLoss {
    /// [`semantic_loss`] over the labelled views' cells together.
    pub total: Tensor,
    /// [`object_hits`] over the labelled views' cells together: `(hits, object cells)`.
    pub object_hits: (usize, usize),
}

impl GeomVla {
    /// `head`'s class logits `(V, G², K)` of every view's patch tokens (Florence-2 over all
    /// views of `obs` with its instruction, as a policy query encodes them).
    pub fn semantic_logits(
        &self,
        obs: &Observation,
        head: &SemanticHead,
    ) -> Result<Tensor, PolicyError> {
        self.check(obs)?;
        let views: Vec<usize> = (0..obs.views.len()).collect();
        Ok(head.logits(&self.encode_vlm(obs, &views)?.patches)?)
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
        let all = self.semantic_logits(obs, head)?;
        let (mut logits, mut targets) = (Vec::new(), Vec::new());
        for (v, target) in labelled {
            logits.push(all.get(v)?);
            targets.push(target);
        }
        let (logits, targets) = (Tensor::cat(&logits, 0)?, Tensor::cat(&targets, 0)?);
        Ok(SemanticLoss {
            total: semantic_loss(&logits, &targets)?,
            object_hits: object_hits(&logits, &targets)?,
        })
    }
}
