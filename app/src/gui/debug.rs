//! The Debug screen: a frame source (a simulated rollout, an episode), optionally a policy,
//! and what they show — the 3D view, camera panels, a timeline, layer toggles, timings.

use super::labelled;
use super::panels::{CameraPanel, show_row};
use crate::frames::sim::SimRollout;
use crate::frames::{Annotator, FrameSource, Loaders};
use crate::jobs::Job;
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::calibration_overlay::CalibrationOverlay;
use geomvla_viewer::debug_frame::DebugFrame;
use geomvla_viewer::render3d::egui_view::view3d;
use geomvla_viewer::render3d::{Layers, OrbitCamera, Scene3d};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Frames per second while playing.
const PLAY_FPS: f64 = 10.0;

/// A source with its policy, between frame jobs.
struct Loaded {
    source: Box<dyn FrameSource>,
    policy: Option<Box<dyn Annotator>>,
}

/// A frame job's result: the source back, the frame index and the frame, and how long
/// reading it took (ms).
type FrameResult = (Option<Loaded>, usize, Result<DebugFrame, String>, f64);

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
    /// Seed of policy queries.
    pub policy_seed: u64,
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
    camera: OrbitCamera,
    open_job: Option<Job<Result<Box<dyn FrameSource>, String>>>,
    policy_job: Option<Job<Result<Box<dyn Annotator>, String>>>,
    pending_policy: Option<Box<dyn Annotator>>,
    loaded: Option<Loaded>,
    frame_job: Option<Job<FrameResult>>,
    source_name: String,
    policy_name: Option<String>,
    len: usize,
    index: usize,
    shown: Option<usize>,
    playing: bool,
    last_advance: f64,
    frame: Option<Arc<DebugFrame>>,
    frame_ms: f64,
    scene: Arc<Scene3d>,
    scene_id: u64,
    /// The layers the scene was built with; `None` when the frame changed since.
    scene_layers: Option<Layers>,
    scene_ms: f64,
    panels: Vec<CameraPanel>,
    /// Whether the source is live (its one frame is read again and again).
    live: bool,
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
            policy_seed: 0,
            layers: Layers::default(),
            timings_visible: true,
            calibration_overlay: false,
            overlay: None,
            source_station: None,
            camera: OrbitCamera::station_default(),
            open_job: None,
            policy_job: None,
            pending_policy: None,
            loaded: None,
            frame_job: None,
            source_name: String::new(),
            policy_name: None,
            len: 0,
            index: 0,
            shown: None,
            playing: false,
            last_advance: 0.0,
            frame: None,
            frame_ms: 0.0,
            scene: Arc::new(Scene3d::default()),
            scene_id: 0,
            scene_layers: None,
            scene_ms: 0.0,
            panels: Vec::new(),
            live: false,
            error: None,
            status: None,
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
        let policy = self.loaded.take().and_then(|l| l.policy);
        self.loaded = Some(Loaded { source, policy });
        self.index = 0;
        self.shown = None;
        self.live = live;
    }

    /// Whether background work is running (loading, rendering a frame).
    pub fn busy(&self) -> bool {
        self.open_job.is_some() || self.policy_job.is_some() || self.frame_job.is_some()
    }

    /// The last status line (for example what "Send to Rerun" did).
    pub fn status(&self) -> Option<&str> {
        self.status.as_deref()
    }

    /// The frame on screen.
    pub fn frame(&self) -> Option<&DebugFrame> {
        self.frame.as_deref()
    }

    /// Starts a simulated rollout of the chosen task and seed as the source.
    pub fn run_sim(&mut self) {
        let (station, task, seed) = (self.station.clone(), self.sim_task, self.sim_seed);
        self.start_open(
            format!("running the {} expert (seed {seed})", task.name()),
            move |p| Ok(Box::new(SimRollout::run(&station, task, seed, p)) as Box<dyn FrameSource>),
        );
    }

    /// Opens the typed episode file with the episode loader.
    pub fn open_episode(&mut self) {
        let Some(open) = self.loaders.open_episode.clone() else {
            return;
        };
        let path = PathBuf::from(self.episode_path.trim());
        self.start_open(format!("opening {}", path.display()), move |_| open(&path));
    }

    fn start_open(
        &mut self,
        label: String,
        work: impl FnOnce(&crate::jobs::Progress) -> Result<Box<dyn FrameSource>, String>
        + Send
        + 'static,
    ) {
        self.error = None;
        self.playing = false;
        self.open_job = Some(Job::spawn(label, work));
    }

    /// Loads the typed checkpoint with the policy loader.
    pub fn load_policy(&mut self) {
        let Some(load) = self.loaders.load_policy.clone() else {
            return;
        };
        self.error = None;
        let path = PathBuf::from(self.checkpoint_path.trim());
        self.policy_job = Some(Job::spawn(
            format!("loading {}", path.display()),
            move |_| load(&path),
        ));
    }

    /// Moves to frame `index` (clamped).
    pub fn seek(&mut self, index: usize) {
        self.index = index.min(self.len.saturating_sub(1));
    }

    fn poll_jobs(&mut self) {
        if let Some(r) = self
            .open_job
            .as_ref()
            .and_then(|j| j.poll(|| Err("the loader crashed".into())))
        {
            self.open_job = None;
            match r {
                Ok(source) if source.is_empty() => {
                    self.error = Some(format!("{} has no frames", source.describe()));
                }
                Ok(source) => {
                    // A frame job still running holds the old source: its result is dropped.
                    self.attach(source, false);
                    self.camera.reset();
                }
                Err(e) => self.error = Some(e),
            }
        }
        if let Some(r) = self
            .policy_job
            .as_ref()
            .and_then(|j| j.poll(|| Err("the loader crashed".into())))
        {
            self.policy_job = None;
            match r {
                Ok(p) => {
                    self.policy_name = Some(p.describe());
                    self.pending_policy = Some(p);
                    self.shown = None;
                }
                Err(e) => self.error = Some(e),
            }
        }
        // A policy loaded while a frame job holds the source is attached when it returns.
        if self.pending_policy.is_some()
            && let Some(l) = &mut self.loaded
        {
            l.policy = self.pending_policy.take();
        }
        if let Some((loaded, index, result, ms)) = self
            .frame_job
            .as_ref()
            .and_then(|j| j.poll(|| (None, 0, Err("reading the frame crashed".into()), 0.0)))
        {
            self.frame_job = None;
            self.loaded = loaded;
            self.frame_ms = ms;
            match result {
                Ok(f) => {
                    if self.live {
                        self.status = None;
                    }
                    self.frame = Some(Arc::new(f));
                    self.shown = Some(index);
                    self.panels.clear();
                    self.scene_layers = None;
                }
                Err(e) if self.live => {
                    self.status = Some(e);
                    self.shown = Some(index);
                }
                Err(e) => {
                    self.error = Some(format!("frame {index}: {e}"));
                    self.shown = Some(index);
                    self.playing = false;
                }
            }
        }
    }

    fn request_frame(&mut self) {
        if self.frame_job.is_some() || self.shown == Some(self.index) {
            return;
        }
        let Some(mut loaded) = self.loaded.take() else {
            return;
        };
        let (index, seed) = (self.index, self.policy_seed);
        self.frame_job = Some(Job::spawn(format!("frame {index}"), move |_| {
            let t = Instant::now();
            let mut result = loaded.source.frame(index);
            if let (Ok(f), Some(p)) = (&mut result, &mut loaded.policy)
                && let Err(e) = p.annotate(f, seed)
            {
                result = Err(format!("policy: {e}"));
            }
            (Some(loaded), index, result, t.elapsed().as_secs_f64() * 1e3)
        }));
    }

    fn rebuild_scene(&mut self, ctx: &egui::Context) {
        // Taken out for the call (the overlay needs `&mut self`) and put back below.
        let Some(frame) = self.frame.take() else {
            return;
        };
        if self.panels.is_empty() {
            let overlays = if self.calibration_overlay {
                self.overlay_images(&frame)
            } else {
                None
            };
            self.panels = frame
                .cameras
                .iter()
                .enumerate()
                .map(|(i, c)| match &overlays {
                    Some(o) => CameraPanel::with_color(ctx, c, &o[i]),
                    None => CameraPanel::new(ctx, c),
                })
                .collect();
        }
        if self.scene_layers != Some(self.layers) {
            let t = Instant::now();
            self.scene = Arc::new(Scene3d::from_frame(&frame, &self.layers));
            self.scene_ms = t.elapsed().as_secs_f64() * 1e3;
            self.scene_id += 1;
            self.scene_layers = Some(self.layers);
        }
        self.frame = Some(frame);
    }

    /// The calibration overlay of `frame`'s cameras through the source's station (the
    /// screen's own when the source has none); on an error it is shown and the overlay
    /// turned off.
    fn overlay_images(&mut self, frame: &DebugFrame) -> Option<Vec<Vec<u8>>> {
        let station = self.source_station.as_ref().unwrap_or(&self.station);
        let result = match &mut self.overlay {
            Some(o) => o.images(frame),
            None => CalibrationOverlay::new(station).and_then(|o| {
                let o = self.overlay.insert(o);
                o.images(frame)
            }),
        };
        match result {
            Ok(images) => Some(images),
            Err(e) => {
                self.error = Some(format!("calibration overlay: {e}"));
                self.calibration_overlay = false;
                None
            }
        }
    }

    /// Draws the screen.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.poll_jobs();
        let now = ui.input(|i| i.time);
        if self.playing && self.frame_job.is_none() && now - self.last_advance >= 1.0 / PLAY_FPS {
            if self.index + 1 < self.len {
                self.index += 1;
            } else {
                self.playing = false;
            }
            self.last_advance = now;
        }
        if self.live && self.frame_job.is_none() && now - self.last_advance >= 1.0 / PLAY_FPS {
            self.shown = None;
            self.last_advance = now;
        }
        self.request_frame();
        self.rebuild_scene(ui.ctx());
        if self.busy() || self.playing || self.live {
            ui.ctx().request_repaint();
        }
        self.keys(ui);

        egui::Panel::top("debug_sources").show(ui, |ui| self.sources_ui(ui));
        egui::Panel::left("debug_side").show(ui, |ui| self.side_ui(ui));
        egui::Panel::bottom("debug_timeline").show(ui, |ui| self.timeline_ui(ui));
        egui::CentralPanel::default().show(ui, |ui| {
            if self.frame.is_some() {
                let size = ui.available_size();
                view3d(
                    ui,
                    size,
                    self.scene.clone(),
                    self.scene_id,
                    &mut self.camera,
                );
            } else {
                ui.centered_and_justified(|ui| {
                    ui.label("Run a simulated episode or open an episode to see it in 3D.");
                });
            }
        });
    }

    fn keys(&mut self, ui: &egui::Ui) {
        let (space, left, right) = ui.input(|i| {
            (
                i.key_pressed(egui::Key::Space),
                i.key_pressed(egui::Key::ArrowLeft),
                i.key_pressed(egui::Key::ArrowRight),
            )
        });
        if ui.ctx().egui_wants_keyboard_input() {
            return;
        }
        if space {
            self.playing = !self.playing;
        }
        if left {
            self.seek(self.index.saturating_sub(1));
        }
        if right {
            self.seek(self.index + 1);
        }
    }

    fn sources_ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let task = &mut self.sim_task;
            labelled(ui, "Simulated episode:", |ui| {
                egui::ComboBox::from_id_salt("debug_task")
                    .selected_text(task.name())
                    .show_ui(ui, |ui| {
                        for t in Task::ALL {
                            ui.selectable_value(task, t, t.name());
                        }
                    })
                    .response
            });
            labelled(ui, "seed", |ui| {
                ui.add(egui::DragValue::new(&mut self.sim_seed))
            });
            if ui
                .add_enabled(self.open_job.is_none(), egui::Button::new("Run"))
                .clicked()
            {
                self.run_sim();
            }
        });
        if self.loaders.open_episode.is_some() {
            ui.horizontal(|ui| {
                labelled(ui, "Episode:", |ui| {
                    ui.add(
                        egui::TextEdit::singleline(&mut self.episode_path)
                            .hint_text("episode_000000.mcap"),
                    )
                });
                if ui
                    .add_enabled(self.open_job.is_none(), egui::Button::new("Open episode"))
                    .clicked()
                {
                    self.open_episode();
                }
            });
        }
        if self.loaders.load_policy.is_some() {
            ui.horizontal(|ui| {
                labelled(ui, "Checkpoint:", |ui| {
                    ui.add(
                        egui::TextEdit::singleline(&mut self.checkpoint_path)
                            .hint_text("checkpoint directory (empty: built-in)"),
                    )
                });
                if ui
                    .add_enabled(
                        self.policy_job.is_none(),
                        egui::Button::new("Load checkpoint"),
                    )
                    .clicked()
                {
                    self.load_policy();
                }
                let seed = labelled(ui, "policy seed", |ui| {
                    ui.add(egui::DragValue::new(&mut self.policy_seed))
                });
                if seed.changed() {
                    self.shown = None;
                }
            });
        }
        if let Some(j) = &self.open_job {
            j.show(ui);
        }
        if let Some(j) = &self.policy_job {
            j.show(ui);
        }
        if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::from_rgb(255, 90, 90), format!("Error: {e}"));
        }
        if let Some(s) = &self.status {
            ui.label(s);
        }
    }

    fn side_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Layers");
        for (label, on) in self.layers.entries() {
            ui.checkbox(on, label);
        }
        if ui
            .checkbox(&mut self.calibration_overlay, "calibration overlay")
            .on_hover_text(
                "camera panels: the table and robot rendered through the station's calibration, \
                 outlined, red where the measured depth is over 10 mm off",
            )
            .changed()
        {
            self.panels.clear();
        }
        ui.separator();
        if !self.source_name.is_empty() {
            ui.label(&self.source_name);
        }
        match &self.policy_name {
            Some(p) => ui.label(format!("policy: {p}")),
            None => ui.label("no policy loaded"),
        };
        if let Some(f) = &self.frame {
            if let Some(p) = &f.prediction
                && !p.trained
            {
                ui.colored_label(
                    egui::Color32::YELLOW,
                    "untrained weights: predictions are noise",
                );
            }
            for w in f.prediction.iter().flat_map(|p| &p.warnings) {
                ui.colored_label(egui::Color32::YELLOW, w);
            }
            if let Some(e) = &f.action_error {
                ui.label(format!(
                    "action error over {} steps:\n{:.1} mm · {:.1}° · gripper {:.2}",
                    e.steps,
                    e.translation_m * 1e3,
                    e.rotation_deg,
                    e.gripper
                ));
            }
        }
        if self.timings_visible {
            ui.separator();
            ui.heading("Timings");
            let ui_ms = ui.input(|i| i.unstable_dt) as f64 * 1e3;
            egui::Grid::new("timings").num_columns(2).show(ui, |ui| {
                let mut row = |name: &str, ms: f64| {
                    ui.label(name);
                    ui.label(format!("{ms:.1} ms"));
                    ui.end_row();
                };
                row("frame read", self.frame_ms);
                if let Some(p) = self.frame.as_ref().and_then(|f| f.prediction.as_ref()) {
                    let t = &p.timings;
                    row("VLM + lifting", t.vlm_ms);
                    row("trajectory denoiser", t.trajectory_ms);
                    row("action denoiser", t.action_ms);
                    row("display trajectories", t.display_ms);
                    row("policy total", t.total_ms);
                }
                row("scene build", self.scene_ms);
                row("UI frame", ui_ms);
            });
        }
        if let Some(send) = self.loaders.send_to_rerun.clone() {
            ui.separator();
            if ui
                .add_enabled(self.frame.is_some(), egui::Button::new("Send to Rerun"))
                .clicked()
                && let Some(f) = &self.frame
            {
                match send(f) {
                    Ok(s) => self.status = Some(s),
                    Err(e) => self.error = Some(e),
                }
            }
        }
    }

    fn timeline_ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let has = self.len > 0;
            if ui.add_enabled(has, egui::Button::new("< Step")).clicked() {
                self.seek(self.index.saturating_sub(1));
            }
            let play = if self.playing { "Pause" } else { "Play" };
            if ui.add_enabled(has, egui::Button::new(play)).clicked() {
                self.playing = !self.playing;
            }
            if ui.add_enabled(has, egui::Button::new("Step >")).clicked() {
                self.seek(self.index + 1);
            }
            let mut i = self.index;
            ui.add_enabled(
                has,
                egui::Slider::new(&mut i, 0..=self.len.saturating_sub(1)).text("frame"),
            );
            if i != self.index {
                self.seek(i);
            }
            if let Some(f) = &self.frame {
                ui.label(format!("t = {:.2} s · {}", f.time_s, f.instruction));
            }
            if self.frame_job.is_some() {
                ui.spinner();
            }
        });
        if !self.panels.is_empty() {
            show_row(ui, &self.panels, 160.0);
        }
    }
}
