//! Training samples for GeomVLA from recorded episodes: one per front-camera frame, with what
//! the policy saw, what the follower did over the next control steps and, optionally, where
//! the front view's anchors went (simulator ground truth or SpatialTrackerV2 pseudo-labels).
//!
//! ```no_run
//! use geomvla_viewer::training_samples::*;
//! # fn demo() -> Result<(), geomvla_viewer::ViewerError> {
//! let opts = SampleOptions {
//!     views: vec!["front".into(), "back".into(), "wrist".into()],
//!     arms: 1,
//!     action_horizon: 16,
//!     anchor_grid: 20,
//!     track_horizon: 15,
//!     track_stride: 3,
//!     frame_stride: 1,
//!     tracks: TrackSource::Simulator,
//!     actions: ActionSource::Follower,
//!     patch_grid: Some(12),
//!     objects: false,
//! };
//! let episodes = session_episodes(&["/data/sessions/today".into()])?;
//! let samples = load_samples(&episodes, &opts, 4)?;
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use crate::error::{ViewerError, data_error};

mod actions;
mod episode;
mod frames;
mod load;
pub mod npz_tracks;
pub mod patch_labels;
pub mod sim_tracks;

pub use episode::episode_samples;
pub use load::{load_samples, session_episodes};

/// Where the anchors' future tracks come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TrackSource {
    /// No tracks (`Sample::tracks` is `None`).
    None,
    /// Exact tracks from the simulator's body-id images and `/sim/body_poses`.
    Simulator,
    /// SpatialTrackerV2 pseudo-labels, one file per sample:
    /// `dir/<episode file stem>/frame_<t:06>_result.npz` (see [`npz_tracks`]).
    SpatialTracker {
        /// The folder holding one sub-folder per episode.
        dir: PathBuf,
    },
}

/// Which joints the demonstrated action chunk is read from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ActionSource {
    /// What the follower did: its measured joints at the next `H_a` steps.
    #[default]
    Follower,
    /// What the follower was told: the leader's joints (through the teleop mapping) at this
    /// and the next `H_a − 1` steps, the ALOHA/ACT convention. A policy trained on these
    /// commands the follower as the demonstrator did, so its tracking lag is the
    /// demonstration's, and with a disturbed scripted expert (`--expert-noise`) the chunk
    /// leads back to the expert's path.
    Leader,
}

/// How episodes become samples.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleOptions {
    /// The model's camera views by name; the first is the front view, which carries the
    /// anchors and defines the sample frames.
    pub views: Vec<String>,
    /// Arms the model controls (the episode's first `arms` arms).
    pub arms: usize,
    /// Control steps `H_a` of the action chunk.
    pub action_horizon: usize,
    /// Anchor grid side `G` (the paper: 20).
    pub anchor_grid: usize,
    /// Future track steps `H` (the paper: 15).
    pub track_horizon: usize,
    /// Front-camera frames per future track step (the paper: 3).
    pub track_stride: usize,
    /// One sample every `frame_stride` front-camera frames.
    pub frame_stride: usize,
    /// Where tracks come from.
    pub tracks: TrackSource,
    /// Where the action chunk comes from.
    pub actions: ActionSource,
    /// With `Some(G)`, each view with body-id images (the simulated cameras) gets its
    /// `G × G` scene-token cells' class fractions, the semantic stage's targets
    /// (`Sample::patch_labels`); `None`: no labels.
    pub patch_grid: Option<usize>,
    /// Fill each observation's task-object poses from the episode's body poses (the
    /// privileged-state diagnostic, `Observation::objects`); an episode without body poses is
    /// then an error.
    pub objects: bool,
}

impl SampleOptions {
    /// Checks the sizes; the error names `path`, the episode being read.
    fn check(&self, path: &Path) -> Result<(), ViewerError> {
        let bad = |what: &str| Err(data_error(path, format!("sample options: {what}")));
        if self.views.is_empty() {
            return bad("no camera views (the first one is the front view)");
        }
        if self.action_horizon == 0 {
            return bad("action_horizon is 0");
        }
        if self.frame_stride == 0 {
            return bad("frame_stride is 0");
        }
        if self.patch_grid == Some(0) {
            return bad("patch_grid is 0");
        }
        if self.tracks != TrackSource::None {
            if self.anchor_grid == 0 {
                return bad("anchor_grid is 0");
            }
            if self.track_horizon == 0 {
                return bad("track_horizon is 0");
            }
            if self.track_stride == 0 {
                return bad("track_stride is 0");
            }
        }
        Ok(())
    }
}
