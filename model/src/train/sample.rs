//! One training sample: what the policy saw at a camera frame, what the demonstrator did over
//! the next `H` control steps, where the front view's anchors went, and what each patch shows.

use crate::observation::Observation;
use crate::policy::ActionTarget;
use crate::semantic::PatchLabels;
use crate::trajectory::TrackTarget;

/// Where a sample came from, for splits, logs and error messages.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SampleOrigin {
    /// The episode file.
    pub episode: String,
    /// Camera frame index `t` of the front view within the episode.
    pub frame: usize,
}

/// One training sample.
#[derive(Clone, Debug)]
pub struct Sample {
    /// Where it came from.
    pub origin: SampleOrigin,
    /// The observation the preset wants (its views by name, proprioception, instruction).
    pub observation: Observation,
    /// The demonstrated action chunk.
    pub action: ActionTarget,
    /// The anchors' future tracks (`None` when the episode has no track source).
    pub tracks: Option<TrackTarget>,
    /// What each view's patches show (`None` when the episode has no body-id images): the
    /// targets of the semantic stage.
    pub patch_labels: Option<PatchLabels>,
}
