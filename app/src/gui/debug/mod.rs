//! The Debug screen: a frame source (a simulated rollout, an episode), optionally a policy,
//! and what they show — the 3D view, camera panels, a timeline, layer toggles, timings.
//!
//! This file holds the screen's state; beside it are its background work (`jobs`: opening
//! sources, loading policies, reading frames), what it builds from a frame (`scene`: the 3D
//! scene and camera panels) and its drawing (`ui`).

mod loading;
mod rebuild;
mod ui;

use super::panels::CameraPanel;
use crate::frames::{Annotator, FrameSource, Loaders, Query};
use crate::gui::file_picker::{FilePicker, PickKind, show_open};
use crate::gui::recent::Recent;
use crate::jobs::Job;
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::calibration_overlay::CalibrationOverlay;
use geomvla_viewer::debug_frame::DebugFrame;
use geomvla_viewer::render3d::Layers;
use geomvla_viewer::render3d::egui_view::ScenePanel;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Frames per second while playing.
const PLAY_FPS: f64 = 10.0;

/// A source with its policy (and a second one to compare), between frame jobs.
struct Loaded {
    source: Box<dyn FrameSource>,
    policy: Option<Box<dyn Annotator>>,
    second: Option<Box<dyn Annotator>>,
}

/// A frame job's result: the source back, the frame index and the frame, and how long
/// reading it took (ms).
type FrameResult = (Option<Loaded>, usize, Result<DebugFrame, String>, f64);

/// An action-error sweep's result: the source back, `(frame, error mm)` per query, and
/// the error that stopped it early.
type SweepResult = (Option<Loaded>, Vec<(usize, f64)>, Option<String>);

/// Which field a file picker fills.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PickTarget {
    Episode,
    Checkpoint,
    SecondCheckpoint,
}

/// The Debug screen's state.
pub struct DebugScreen {
    station: StationConfig,
    loaders: Loaders,
    /// Task and seed of the simulated rollout to run.
    pub sim_task: Task,
    pub sim_seed: u64,
    /// Episode file and checkpoint directory typed in.
    pub episode_path: String,
    pub checkpoint_path: String,
    /// A second checkpoint directory typed in, to compare with the first on every frame.
    pub second_checkpoint_path: String,
    /// Seed of policy queries.
    pub policy_seed: u64,
    /// Chunks sampled per query (seeds `policy_seed`, `+1`, …), to see their spread.
    pub policy_samples: usize,
    /// Another instruction typed in, and the one the queries compare with (set by "Ask").
    pub other_instruction: String,
    compared_instruction: Option<String>,
    /// What the last frame job asked.
    asked: Option<Query>,
    /// Which layers the 3D view draws.
    pub layers: Layers,
    /// Whether the timings panel is drawn (goldens turn it off: timings vary run to run).
    pub timings_visible: bool,
    /// Whether the camera panels show the calibration overlay instead of the colour image.
    pub calibration_overlay: bool,
    /// The renderer of the overlay, for the source's station.
    overlay: Option<CalibrationOverlay>,
    /// The station the source's frames come from, when it says.
    source_station: Option<StationConfig>,
    view: ScenePanel,
    open_job: Option<Job<Result<Box<dyn FrameSource>, String>>>,
    policy_job: Option<Job<Result<Box<dyn Annotator>, String>>>,
    pending_policy: Option<Box<dyn Annotator>>,
    second_job: Option<Job<Result<Box<dyn Annotator>, String>>>,
    /// The second checkpoint loaded and waiting for the source, or `Some(None)`: drop it.
    pending_second: Option<Option<Box<dyn Annotator>>>,
    second_name: Option<String>,
    loaded: Option<Loaded>,
    frame_job: Option<Job<FrameResult>>,
    sweep_job: Option<Job<SweepResult>>,
    /// Each query's mean action-error translation (mm) by frame, for the timeline's plot:
    /// the frames shown so far and those a sweep queried.
    errors: std::collections::BTreeMap<usize, f64>,
    /// Where the error plot was drawn last (tests click in it).
    pub error_plot_rect: Option<egui::Rect>,
    source_name: String,
    policy_name: Option<String>,
    len: usize,
    index: usize,
    shown: Option<usize>,
    playing: bool,
    last_advance: f64,
    frame: Option<Arc<DebugFrame>>,
    frame_ms: f64,
    /// The layers the scene was built with; `None` when the frame changed since.
    scene_layers: Option<Layers>,
    scene_ms: f64,
    panels: Vec<CameraPanel>,
    /// Whether the source is live (its one frame is read again and again).
    live: bool,
    /// Episodes and checkpoints opened lately (kept in a file only after `keep_recent`).
    pub recent: Recent,
    /// The episode and checkpoint being opened, for the recent list once they open.
    opening_episode: Option<PathBuf>,
    loading_checkpoint: Option<PathBuf>,
    /// The anchor clicked in the 3D view (kept across frames: the same grid cell) and the
    /// one under the pointer.
    pub picked_anchor: Option<usize>,
    hovered_anchor: Option<usize>,
    /// The simulated body whose anchors' trajectories are highlighted (kept across frames by
    /// name).
    pub picked_body: Option<String>,
    /// Where the 3D view was drawn last (tests point into it).
    pub view_rect: Option<egui::Rect>,
    /// The file picker open, and the field it fills.
    picker: Option<(PickTarget, FilePicker)>,
    /// The last error, shown until the next action.
    pub error: Option<String>,
    status: Option<String>,
}

impl DebugScreen {
    /// A screen with nothing open.
    pub fn new(station: StationConfig, loaders: Loaders) -> Self {
        Self {
            station,
            loaders,
            sim_task: Task::StackBlocks,
            sim_seed: 0,
            episode_path: String::new(),
            checkpoint_path: String::new(),
            second_checkpoint_path: String::new(),
            policy_seed: 0,
            policy_samples: 1,
            other_instruction: String::new(),
            compared_instruction: None,
            asked: None,
            layers: Layers::default(),
            timings_visible: true,
            calibration_overlay: false,
            overlay: None,
            source_station: None,
            view: ScenePanel::default(),
            open_job: None,
            policy_job: None,
            pending_policy: None,
            second_job: None,
            pending_second: None,
            second_name: None,
            loaded: None,
            frame_job: None,
            sweep_job: None,
            errors: Default::default(),
            error_plot_rect: None,
            source_name: String::new(),
            policy_name: None,
            len: 0,
            index: 0,
            shown: None,
            playing: false,
            last_advance: 0.0,
            frame: None,
            frame_ms: 0.0,
            scene_layers: None,
            scene_ms: 0.0,
            panels: Vec::new(),
            live: false,
            recent: Recent::default(),
            picker: None,
            picked_anchor: None,
            picked_body: None,
            hovered_anchor: None,
            view_rect: None,
            opening_episode: None,
            loading_checkpoint: None,
            error: None,
            status: None,
        }
    }

    /// Keeps the recent episodes and checkpoints in `file` (read now, written on each open).
    pub fn keep_recent(&mut self, file: &Path) {
        let (recent, err) = Recent::load(file);
        self.recent = recent;
        if err.is_some() {
            self.error = err;
        }
    }

    /// The open file picker (tests type into it).
    pub fn picker_mut(&mut self) -> Option<&mut FilePicker> {
        self.picker.as_mut().map(|(_, p)| p)
    }

    fn open_picker(&mut self, target: PickTarget) {
        let (kind, field) = match target {
            PickTarget::Episode => (PickKind::Episode, &self.episode_path),
            PickTarget::Checkpoint => (PickKind::Checkpoint, &self.checkpoint_path),
            PickTarget::SecondCheckpoint => (PickKind::Checkpoint, &self.second_checkpoint_path),
        };
        let start = PathBuf::from(field.trim());
        self.picker = Some((target, FilePicker::new(kind, &start)));
    }

    fn show_picker(&mut self, ctx: &egui::Context) {
        let Some((target, path)) = show_open(&mut self.picker, ctx) else {
            return;
        };
        let text = path.display().to_string();
        match target {
            PickTarget::Episode => {
                self.episode_path = text;
                self.open_episode();
            }
            PickTarget::Checkpoint => {
                self.checkpoint_path = text;
                self.load_policy();
            }
            PickTarget::SecondCheckpoint => {
                self.second_checkpoint_path = text;
                self.load_second_policy();
            }
        }
    }

    /// Opens a path dropped on the window: an `.mcap` episode, or a checkpoint folder (one
    /// holding `config.json`).
    pub fn open_dropped(&mut self, path: &Path) {
        if path.is_dir() && path.join("config.json").is_file() {
            self.checkpoint_path = path.display().to_string();
            self.load_policy();
        } else if path.extension().is_some_and(|e| e == "mcap") {
            self.episode_path = path.display().to_string();
            self.open_episode();
        } else {
            self.error = Some(format!(
                "{}: not an episode (.mcap) nor a checkpoint folder (with config.json)",
                path.display()
            ));
        }
    }

    /// Shows `source`, keeping the loaded policy; a `live` source is read again at the play
    /// rate, its read errors shown as status (a live frame may not be there yet).
    pub fn attach(&mut self, source: Box<dyn FrameSource>, live: bool) {
        self.error = None;
        self.playing = false;
        self.open_job = None;
        self.frame_job = None;
        self.source_name = source.describe();
        self.len = source.len();
        self.source_station = source.station().cloned();
        self.overlay = None;
        let (policy, second) = self
            .loaded
            .take()
            .map_or((None, None), |l| (l.policy, l.second));
        self.loaded = Some(Loaded {
            source,
            policy,
            second,
        });
        self.index = 0;
        self.shown = None;
        self.live = live;
        self.errors.clear();
    }

    /// Whether background work is running (loading, rendering a frame).
    pub fn busy(&self) -> bool {
        self.open_job.is_some()
            || self.policy_job.is_some()
            || self.second_job.is_some()
            || self.frame_job.is_some()
            || self.sweep_job.is_some()
    }

    /// The last status line (for example what "Send to Rerun" did).
    pub fn status(&self) -> Option<&str> {
        self.status.as_deref()
    }

    /// The plotted action errors, `(frame, mm)` in frame order.
    pub fn errors(&self) -> Vec<(usize, f64)> {
        self.errors.iter().map(|(i, e)| (*i, *e)).collect()
    }

    /// The last frame read (the source's frame, with the policy's query when one is loaded)
    /// and the last 3D scene build, milliseconds.
    pub fn read_and_scene_ms(&self) -> (f64, f64) {
        (self.frame_ms, self.scene_ms)
    }

    /// The frame on screen.
    pub fn frame(&self) -> Option<&DebugFrame> {
        self.frame.as_deref()
    }

    /// Samples `n` chunks per query from now on (at least one), starting with the frame on
    /// screen.
    pub fn set_policy_samples(&mut self, n: usize) {
        self.policy_samples = n.max(1);
        self.shown = None;
    }

    /// Asks every query with the typed other instruction as well (none when it is empty),
    /// starting with the frame on screen.
    pub fn compare_instruction(&mut self) {
        let text = self.other_instruction.trim();
        self.compared_instruction = (!text.is_empty()).then(|| text.to_string());
        self.shown = None;
    }

    /// The 3D view's camera now.
    pub fn view_camera(&self) -> geomvla_viewer::render3d::VirtualCamera {
        self.view.camera.camera()
    }

    /// Moves to frame `index` (clamped).
    pub fn seek(&mut self, index: usize) {
        self.index = index.min(self.len.saturating_sub(1));
    }
}
