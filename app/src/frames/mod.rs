//! Where the Debug screen's and `geomvla snapshot`'s frames and predictions come from. They
//! only know these traits; the app plugs in the simulated station ([`sim`]), recorded episodes
//! and the policy runner ([`recorded`]) and the Collect session ([`live`]) ([`Loaders`]).

pub mod live;
pub mod recorded;
pub mod sim;

use geomvla_recorder::station::StationConfig;
use geomvla_viewer::debug_frame::{AlternativePrediction, DebugFrame};
use std::path::Path;
use std::sync::Arc;

/// A sequence of debug frames (an episode, a simulated rollout).
pub trait FrameSource: Send {
    /// What it is, for the title bar (file name, task and seed).
    fn describe(&self) -> String;
    /// Number of frames.
    fn len(&self) -> usize;
    /// Whether it has no frames.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Frame `index` (< `len`); the error says what is wrong with the data.
    fn frame(&mut self, index: usize) -> Result<DebugFrame, String>;
    /// The station the frames were recorded on (its calibration draws the overlay), when the
    /// source knows it.
    fn station(&self) -> Option<&StationConfig> {
        None
    }
}

/// A policy that fills a frame's prediction (and its error against the recorded future).
pub trait Annotator: Send {
    /// The checkpoint, for the status line.
    fn describe(&self) -> String;
    /// Asks the policy what `query` says on `frame` and stores the answers in it.
    fn annotate(&mut self, frame: &mut DebugFrame, query: &Query) -> Result<(), String>;
}

/// What to ask a policy on one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Query {
    /// Flow-noise seed of the prediction.
    pub seed: u64,
    /// Chunks to sample in all: the prediction, then seeds `seed + 1, …` as alternatives.
    pub samples: usize,
    /// Another instruction to ask with as well (with `seed`), to compare.
    pub other_instruction: Option<String>,
}

impl Query {
    /// The prediction alone, with `seed`.
    pub fn seed(seed: u64) -> Self {
        Self {
            seed,
            samples: 1,
            other_instruction: None,
        }
    }
}

/// Opens an episode file as a frame source.
pub type OpenEpisode = Arc<dyn Fn(&Path) -> Result<Box<dyn FrameSource>, String> + Send + Sync>;
/// Loads a checkpoint directory as an annotator.
pub type LoadPolicy = Arc<dyn Fn(&Path) -> Result<Box<dyn Annotator>, String> + Send + Sync>;
/// Sends one frame to Rerun.
pub type SendToRerun = Arc<dyn Fn(&DebugFrame) -> Result<String, String> + Send + Sync>;

/// The loaders the Debug screen offers; a control is shown only when its loader is set.
#[derive(Clone, Default)]
pub struct Loaders {
    pub open_episode: Option<OpenEpisode>,
    pub load_policy: Option<LoadPolicy>,
    pub send_to_rerun: Option<SendToRerun>,
}

/// Adds `second`'s prediction on `frame` (same seed) to the frame's alternatives;
/// `label` names it. The frame's own prediction, error and alternatives are kept.
pub fn compare_checkpoint(
    second: &mut dyn Annotator,
    label: &str,
    frame: &mut DebugFrame,
    seed: u64,
) -> Result<(), String> {
    // The second policy annotates the frame in place (no copy of its images and cloud);
    // what the first put there is set aside and put back, whatever the query gave.
    let first = frame.prediction.take();
    let first_error = frame.action_error.take();
    let alternatives = std::mem::take(&mut frame.alternatives);
    let asked = second.annotate(frame, &Query::seed(seed));
    let prediction = std::mem::replace(&mut frame.prediction, first);
    frame.action_error = first_error;
    frame.alternatives = alternatives;
    asked?;
    if let Some(prediction) = prediction {
        frame.alternatives.push(AlternativePrediction {
            seed,
            instruction: None,
            checkpoint: Some(label.to_string()),
            prediction,
        });
    }
    Ok(())
}
