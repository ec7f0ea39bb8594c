//! The Collect screen: set up a session (station, leader, task, instruction), then record it
//! with the recorder's own lifecycle — countdown, record, next, re-record, success marks,
//! stop — watching the cameras, the posed follower, the scene and the joints live. The
//! station runs from the moment it is chosen (a preview: nothing recorded, no directory made),
//! so framing, lighting and the robot can be checked before recording; changing the station,
//! leader, rig or task restarts it.

use super::file_picker::{FilePicker, PickKind, show_open};
use super::labelled;
use super::panels::{CameraPanel, show_row};
use super::session::CollectSession;
use crate::frames::live::{LiveSlot, LiveSource};
use crate::recording::{LeaderKind, RobotKind, SessionOptions};
use geomvla_recorder::episode::{IndexEntry, Tick};
use geomvla_recorder::lifecycle::LifecycleEvent;
use geomvla_recorder::record::RecorderStatus;
use geomvla_recorder::sim::{SimWorld, Task};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::arm::{ARM_JOINTS, JOINT_NAMES};
use geomvla_viewer::cloud::SIM_GUI_CLOUD_STRIDE;
use geomvla_viewer::debug_frame::{ArmPose, CameraFrame, DebugFrame, PointCloud};
use geomvla_viewer::render3d::egui_view::ScenePanel;
use geomvla_viewer::render3d::sim_frame::lift_cloud;
use geomvla_viewer::render3d::{Layers, Scene3d};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;

/// What a picker opened from the Collect screen fills.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CollectPick {
    Station,
    Rig,
    SessionFolder,
}

/// Seconds of joint history in the plots.
const PLOT_SECONDS: f64 = 10.0;

/// The Collect screen's state.
pub struct CollectScreen {
    /// The session settings, as `geomvla record` takes them.
    pub args: SessionOptions,
    /// Rig file typed in (robot or leader `aloha`).
    pub rig_path: String,
    /// Station file typed in (empty: the built-in simulated station).
    pub station_path: String,
    station: StationConfig,
    session: Option<CollectSession>,
    /// Where the session stands, from the recorder.
    pub phase: String,
    /// Every status line of the session so far.
    pub log: Vec<String>,
    /// Episodes kept so far.
    pub episodes: Vec<IndexEntry>,
    /// The recorder's summary once the session ended.
    pub finished: Option<String>,
    /// The last error.
    pub error: Option<String>,
    /// Joint history: seconds since the preview or the episode started, joint angles.
    history: VecDeque<(f64, [f64; 7])>,
    /// Stamp of the first tick of the preview or episode (the plots' time origin), ns.
    history_origin_ns: Option<u64>,
    /// The episode the plots' time counts from (`None`: the preview's start).
    plot_episode: Option<u32>,
    /// Where the plots were drawn last frame (the golden test masks their moving axes).
    plot_rects: Vec<egui::Rect>,
    /// The station settings of the running preview, or of the one that failed to start (not
    /// tried again until they change or "Start session" is pressed).
    preview_key: Option<String>,
    /// The cloud lifted from the latest camera frames.
    cloud: PointCloud,
    /// New frames came since the cloud was lifted; the scene must be built again.
    cloud_stale: bool,
    scene_stale: bool,
    /// Names of the simulated bodies (by id) the cameras' body-id images show.
    body_names: Vec<(u16, String)>,
    /// "Start session" was pressed while the preview was restarting: begin once it runs.
    start_requested: bool,
    /// The file picker open, and the field it fills.
    picker: Option<(CollectPick, FilePicker)>,
    last_tick: Option<Tick>,
    panels: Vec<CameraPanel>,
    view: ScenePanel,
    arms: Vec<ArmPose>,
    cameras: Vec<CameraFrame>,
    live: LiveSlot,
}

impl CollectScreen {
    /// A screen set up for the scripted expert on `station`, the follower shown at the
    /// start pose.
    pub fn new(station: StationConfig) -> Self {
        let start: Vec<[f64; 7]> = SimWorld::new(station.clone(), Vec::new())
            .arms
            .iter()
            .map(|a| a.position)
            .collect();
        let mut screen = Self {
            args: SessionOptions {
                episodes: 3,
                ..SessionOptions::scripted(
                    Task::StackBlocks.name(),
                    PathBuf::from("geomvla-session"),
                )
            },
            rig_path: String::new(),
            station_path: String::new(),
            station,
            session: None,
            phase: "not started".into(),
            log: Vec::new(),
            episodes: Vec::new(),
            finished: None,
            error: None,
            history: VecDeque::new(),
            history_origin_ns: None,
            plot_episode: None,
            plot_rects: Vec::new(),
            preview_key: None,
            cloud: PointCloud::default(),
            cloud_stale: false,
            scene_stale: true,
            body_names: Vec::new(),
            start_requested: false,
            picker: None,
            last_tick: None,
            panels: Vec::new(),
            view: ScenePanel::default(),
            arms: Vec::new(),
            cameras: Vec::new(),
            live: LiveSlot::default(),
        };
        screen.pose_arms(&start);
        screen
    }

    /// Whether a session is running (begun, not a preview).
    pub fn running(&self) -> bool {
        self.session.as_ref().is_some_and(CollectSession::begun)
    }

    /// Whether the station is previewing (running, no session begun).
    pub fn previewing(&self) -> bool {
        self.session.as_ref().is_some_and(|s| !s.begun())
    }

    /// The settings a preview depends on: a change restarts it.
    fn station_key(&self) -> String {
        let a = &self.args;
        format!(
            "{:?}|{:?}|{}|{}|{}|{}|{:?}",
            a.robot, a.leader, self.rig_path, self.station_path, a.task, a.seed, a.cameras
        )
    }

    fn apply_paths(&mut self) {
        let path = |s: &str| (!s.trim().is_empty()).then(|| PathBuf::from(s.trim()));
        self.args.rig = path(&self.rig_path);
        self.args.station = path(&self.station_path);
    }

    /// Starts the station preview with the current settings (an error is shown and not
    /// retried until the settings change). `true` when it runs.
    fn start_preview(&mut self) -> bool {
        self.apply_paths();
        self.preview_key = Some(self.station_key());
        let station = match crate::station::load_station(self.args.station.as_deref()) {
            Ok(s) => s,
            Err(e) => {
                self.error = Some(format!("{e:#}"));
                return false;
            }
        };
        match CollectSession::preview(&self.args, station.cameras.len()) {
            Ok(s) => {
                self.error = None;
                self.body_names = match (self.args.robot, Task::from_name(&self.args.task)) {
                    (RobotKind::Sim, Ok(task)) => {
                        SimWorld::new(station.clone(), task.layout(self.args.seed))
                            .body_poses()
                            .into_iter()
                            .map(|b| (b.id, b.name))
                            .collect()
                    }
                    _ => Vec::new(),
                };
                self.station = station;
                self.session = Some(s);
                self.panels.clear();
                self.cameras.clear();
                self.cloud = PointCloud::default();
                self.clear_history(None);
                self.phase = "previewing (not recording)".into();
                true
            }
            Err(e) => {
                self.error = Some(format!("{e:#}"));
                false
            }
        }
    }

    /// Keeps the preview running with the current settings: started when none runs, restarted
    /// (once the old one has closed its devices) when the station settings changed.
    fn keep_previewing(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() && !self.start_requested {
            return; // a path being typed: wait until it is done
        }
        let key = self.station_key();
        match &mut self.session {
            Some(s) if !s.begun() && self.preview_key.as_ref() != Some(&key) => s.end_preview(),
            Some(_) => {}
            None if self.preview_key.as_ref() != Some(&key) => {
                if self.start_preview() {
                    self.begin_requested();
                } else {
                    self.start_requested = false;
                }
            }
            None => {}
        }
    }

    /// Ends a preview (another screen is shown: its cameras would only cost CPU there); the
    /// Collect screen starts it again when shown.
    pub fn pause_preview(&mut self) {
        if let Some(s) = &mut self.session
            && !s.begun()
        {
            s.end_preview();
            self.preview_key = None;
        }
    }

    /// Starts the session with the current settings: the preview becomes the session (the
    /// station's devices stay open). A preview of other settings is ended first and the
    /// session begins once the new one runs (its devices are opened after the old one closed
    /// them).
    pub fn start(&mut self) {
        if self.running() {
            return;
        }
        self.error = None;
        self.finished = None;
        self.episodes.clear();
        self.log.clear();
        self.start_requested = true;
        let current = self.previewing() && self.preview_key.as_ref() == Some(&self.station_key());
        match &mut self.session {
            Some(s) if !current => {
                s.end_preview();
                self.preview_key = None;
            }
            Some(_) => self.begin_requested(),
            None => {
                if self.start_preview() {
                    self.begin_requested();
                } else {
                    self.start_requested = false;
                }
            }
        }
    }

    /// Begins the session "Start session" asked for on the running preview.
    fn begin_requested(&mut self) {
        if !std::mem::take(&mut self.start_requested) {
            return;
        }
        self.apply_paths();
        let args = self.args.clone();
        let Some(s) = &mut self.session else { return };
        match s.begin(&args) {
            Ok(()) => self.phase = "starting".into(),
            Err(e) => self.error = Some(format!("{e:#}")),
        }
    }

    fn clear_history(&mut self, episode: Option<u32>) {
        self.history.clear();
        self.history_origin_ns = None;
        self.plot_episode = episode;
    }

    /// Sends a lifecycle event to the running session.
    pub fn send(&self, event: LifecycleEvent) {
        if let Some(s) = &self.session {
            s.send(event);
        }
    }

    /// Takes in what the session reported (the GUI calls this every frame, whichever screen
    /// is shown).
    pub fn poll(&mut self, ctx: &egui::Context) {
        let Some(s) = &self.session else { return };
        for st in s.status.try_iter() {
            self.phase = match st {
                RecorderStatus::Unindexed(files) => format!(
                    "not in the index (cut off by a crash?), kept: {}; repair with `geomvla \
                     inspect FILE --recover OUT.mcap`",
                    files.join(", ")
                ),
                RecorderStatus::Countdown { slot } => format!("countdown to episode {slot}"),
                RecorderStatus::Recording { episode } => {
                    self.history.clear();
                    self.history_origin_ns = None;
                    self.plot_episode = Some(episode);
                    format!("recording episode {episode}")
                }
                RecorderStatus::Saved(e) => {
                    let text = format!("saved {}", e.file);
                    self.episodes.push(e);
                    text
                }
                RecorderStatus::Failed(e) => {
                    let text = format!(
                        "EPISODE {} FAILED ({}): {}",
                        e.episode,
                        e.file,
                        e.error.as_deref().unwrap_or("writer error")
                    );
                    self.episodes.push(e);
                    text
                }
                RecorderStatus::Discarded { episode } => {
                    // Re-record between episodes discards the last kept one.
                    self.episodes.retain(|e| e.episode != episode);
                    format!("discarded episode {episode}")
                }
                RecorderStatus::Reset => "reset period".into(),
                RecorderStatus::Stopped => "stopped".into(),
            };
            self.log.push(self.phase.clone());
        }
        let mut moved = false;
        for t in s.live.ticks.try_iter() {
            if let Some(a) = t.arms.first() {
                let origin = *self.history_origin_ns.get_or_insert(t.stamp_ns);
                let since = t.stamp_ns.saturating_sub(origin) as f64 * 1e-9;
                self.history.push_back((since, a.follower.position));
            }
            self.last_tick = Some(t);
            moved = true;
        }
        if let Some(&(latest, _)) = self.history.back() {
            while self
                .history
                .front()
                .is_some_and(|(t, _)| latest - t > PLOT_SECONDS)
            {
                self.history.pop_front();
            }
        }
        let mut updated = false;
        let mut latest: Vec<Option<_>> = vec![None; self.station.cameras.len()];
        for f in s.live.frames.try_iter() {
            if let Some(i) = self.station.cameras.iter().position(|c| c.name == f.camera) {
                latest[i] = Some(f);
            }
        }
        for (i, f) in latest.into_iter().enumerate() {
            let Some(f) = f else { continue };
            let cfg = &self.station.cameras[i];
            let Some(t_world_cam) = cfg
                .mount
                .t_base_cam(|arm| self.arms.get(arm).map(|a| a.ee_pose))
            else {
                continue;
            };
            let cam = CameraFrame {
                name: f.camera,
                intrinsics: cfg.intrinsics,
                t_world_cam,
                rgb: f.color,
                depth_mm: f.depth_mm,
                body_id: f.body_id,
            };
            let panel = CameraPanel::new(ctx, &cam);
            match self.panels.iter_mut().find(|p| p.name == panel.name) {
                Some(p) => *p = panel,
                None => self.panels.push(panel),
            }
            match self.cameras.iter_mut().find(|c| c.name == cam.name) {
                Some(c) => *c = cam,
                None => self.cameras.push(cam),
            }
            // In the station's order, whichever camera's frame came first.
            let order = |name: &str| self.station.cameras.iter().position(|c| c.name == name);
            self.panels.sort_by_key(|p| order(&p.name));
            self.cameras.sort_by_key(|c| order(&c.name));
            updated = true;
        }
        let begun = s.begun();
        let done = s.done.poll(|| Err("the recorder thread crashed".into()));
        if moved {
            self.pose_follower();
        }
        if updated {
            self.cloud_stale = true;
            self.scene_stale = true;
        }
        // Only while the Debug screen is attached (the Collect screen lifts its cloud when it
        // draws): lifting costs a few ms.
        if updated && Arc::strong_count(&self.live) > 1 {
            self.lift_if_stale();
            self.publish_live();
        }
        if let Some(r) = done {
            self.session = None;
            match r {
                // A preview ended (settings changed, another screen): nothing to report.
                Ok(_) if !begun => {}
                Err(e) if !begun => {
                    self.error = Some(e);
                    self.phase = "preview failed".into();
                }
                Ok(report) => {
                    let unhealthy = report.episodes.iter().filter(|e| !e.health.healthy).count();
                    self.finished = Some(format!(
                        "session {}: {} episodes kept, {unhealthy} unhealthy",
                        report.dir.display(),
                        report.episodes.len()
                    ));
                    self.episodes = report.episodes;
                    self.phase = "stopped".into();
                    // The next preview starts when the screen is drawn again.
                    self.preview_key = None;
                }
                Err(e) => {
                    self.error = Some(e);
                    self.phase = "failed".into();
                    self.preview_key = None;
                }
            }
        }
    }

    /// Poses the follower of the last tick in the 3D view (when it moved).
    fn pose_follower(&mut self) {
        let Some(t) = &self.last_tick else { return };
        let joints: Vec<[f64; 7]> = t.arms.iter().map(|a| a.follower.position).collect();
        let posed: Vec<[f64; 7]> = self.arms.iter().map(|a| a.joints).collect();
        if joints != posed {
            self.pose_arms(&joints);
        }
    }

    fn lift_if_stale(&mut self) {
        if self.cloud_stale {
            self.cloud = lift_cloud(&self.cameras, SIM_GUI_CLOUD_STRIDE);
            self.cloud_stale = false;
        }
    }

    /// Rebuilds the 3D view's scene when the follower moved or new frames came (once per
    /// drawn frame, not per tick).
    fn refresh_view(&mut self) {
        self.lift_if_stale();
        if self.scene_stale {
            self.show_scene();
            self.scene_stale = false;
        }
    }

    /// Shows the followers at `joints` (per arm) in the 3D view.
    fn pose_arms(&mut self, joints: &[[f64; 7]]) {
        let arms = self
            .station
            .arms
            .iter()
            .zip(joints)
            .map(|(cfg, &q)| {
                let arm: [f64; ARM_JOINTS] = std::array::from_fn(|i| q[i]);
                let finger = cfg.gripper.follower_to_finger(q[6]);
                ArmPose {
                    name: cfg.name.clone(),
                    model: Arc::new(cfg.follower.clone()),
                    t_world_base: cfg.t_base_arm,
                    joints: q,
                    finger,
                    link_poses: cfg
                        .follower
                        .link_poses(&arm, finger)
                        .into_iter()
                        .map(|p| cfg.t_base_arm * p)
                        .collect(),
                    ee_pose: cfg.t_base_arm * cfg.follower.ee_pose(&arm),
                }
            })
            .collect();
        self.arms = arms;
        self.scene_stale = true;
    }

    /// The 3D view: the posed followers, the cameras and the cloud lifted from their latest
    /// frames (the table and objects of the simulator, whatever an RGB-D camera sees).
    fn show_scene(&mut self) {
        let frame = DebugFrame {
            arms: self.arms.clone(),
            // The frustums need each camera's calibration and pose, not its images.
            cameras: self
                .cameras
                .iter()
                .map(|c| CameraFrame {
                    name: c.name.clone(),
                    intrinsics: c.intrinsics,
                    t_world_cam: c.t_world_cam,
                    rgb: Vec::new(),
                    depth_mm: Vec::new(),
                    body_id: Vec::new(),
                })
                .collect(),
            cloud: self.cloud.clone(),
            ..Default::default()
        };
        self.view
            .set_scene(Scene3d::from_frame(&frame, &Layers::default()));
    }

    /// The session as a frame source (its latest pose and cameras).
    pub fn live_source(&self) -> LiveSource {
        LiveSource(self.live.clone())
    }

    fn publish_live(&self) {
        let (frame, time_s) = self.last_tick.as_ref().map_or((0, 0.0), |t| {
            (self.history.len() as u64, t.stamp_ns as f64 * 1e-9)
        });
        let instruction = self.args.instruction.clone().unwrap_or_else(|| {
            Task::from_name(&self.args.task)
                .map(|t| t.instruction().to_string())
                .unwrap_or_default()
        });
        let live = DebugFrame {
            frame,
            time_s,
            instruction,
            cloud: self.cloud.clone(),
            cameras: self.cameras.clone(),
            body_names: self.body_names.clone(),
            arms: self.arms.clone(),
            ..Default::default()
        };
        if let Ok(mut slot) = self.live.lock() {
            *slot = Some(live);
        }
    }

    fn keys(&self, ui: &egui::Ui) {
        let Some(s) = &self.session else { return };
        if ui.ctx().egui_wants_keyboard_input() {
            return;
        }
        ui.input(|i| {
            for e in &i.events {
                match e {
                    egui::Event::Text(t) => t.bytes().for_each(|b| s.key(b)),
                    egui::Event::Key {
                        key: egui::Key::Escape,
                        pressed: true,
                        ..
                    } => s.key(0x1b),
                    _ => {}
                }
            }
        });
    }

    /// Draws the screen.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.poll(ui.ctx());
        self.show_picker(ui.ctx());
        self.keep_previewing(ui.ctx());
        self.refresh_view();
        self.keys(ui);
        if self.session.is_some() {
            ui.ctx().request_repaint();
        }
        egui::Panel::top("collect_setup").show(ui, |ui| self.setup_ui(ui));
        egui::Panel::left("collect_episodes")
            .default_size(300.0)
            .show(ui, |ui| self.episodes_ui(ui));
        egui::Panel::bottom("collect_live").show(ui, |ui| {
            self.plots_ui(ui);
            show_row(ui, &self.panels, 160.0);
        });
        egui::CentralPanel::default().show(ui, |ui| {
            self.view.show(ui);
        });
    }

    /// Opens the picker for `target`, starting where its field points.
    fn open_picker(&mut self, target: CollectPick) {
        let (kind, start) = match target {
            CollectPick::Station => (PickKind::Toml, PathBuf::from(self.station_path.trim())),
            CollectPick::Rig => (PickKind::Toml, PathBuf::from(self.rig_path.trim())),
            CollectPick::SessionFolder => (PickKind::Folder, self.args.out.clone()),
        };
        self.picker = Some((target, FilePicker::new(kind, &start)));
    }

    /// Draws the open picker and fills its field with what was picked (a new station or rig
    /// restarts the preview).
    fn show_picker(&mut self, ctx: &egui::Context) {
        let Some((target, path)) = show_open(&mut self.picker, ctx) else {
            return;
        };
        let text = path.display().to_string();
        match target {
            CollectPick::Station => self.station_path = text,
            CollectPick::Rig => self.rig_path = text,
            CollectPick::SessionFolder => self.args.out = path,
        }
    }

    fn setup_ui(&mut self, ui: &mut egui::Ui) {
        let idle = !self.running();
        ui.add_enabled_ui(idle, |ui| {
            ui.horizontal(|ui| {
                ui.label("Station:");
                ui.radio_value(&mut self.args.robot, RobotKind::Sim, "simulated");
                ui.radio_value(&mut self.args.robot, RobotKind::Aloha, "Dynamixel rig");
                if self.args.robot == RobotKind::Aloha || self.args.leader == LeaderKind::Aloha {
                    labelled(ui, "Rig:", |ui| {
                        ui.add(egui::TextEdit::singleline(&mut self.rig_path).hint_text("rig.toml"))
                    });
                    if ui.button("Browse rigs…").clicked() {
                        self.open_picker(CollectPick::Rig);
                    }
                }
                labelled(ui, "Station file:", |ui| {
                    ui.add(
                        egui::TextEdit::singleline(&mut self.station_path)
                            .hint_text("built-in simulated ALOHA2")
                            .desired_width(180.0),
                    )
                });
                if ui.button("Browse stations…").clicked() {
                    self.open_picker(CollectPick::Station);
                }
                let leader = &mut self.args.leader;
                labelled(ui, "Leader:", |ui| {
                    egui::ComboBox::from_id_salt("collect_leader")
                        .selected_text(format!("{leader:?}").to_lowercase())
                        .show_ui(ui, |ui| {
                            for (k, name) in [
                                (LeaderKind::Scripted, "scripted"),
                                (LeaderKind::Keyboard, "keyboard"),
                                (LeaderKind::Gamepad, "gamepad"),
                                (LeaderKind::Aloha, "aloha"),
                            ] {
                                ui.selectable_value(leader, k, name);
                            }
                        })
                        .response
                });
            });
            ui.horizontal(|ui| {
                let task = &mut self.args.task;
                labelled(ui, "Task:", |ui| {
                    egui::ComboBox::from_id_salt("collect_task")
                        .selected_text(task.clone())
                        .show_ui(ui, |ui| {
                            for t in Task::ALL {
                                ui.selectable_value(task, t.name().to_string(), t.name());
                            }
                        })
                        .response
                });
                let mut instruction = self.args.instruction.clone().unwrap_or_default();
                let hint = Task::from_name(&self.args.task)
                    .map(|t| t.instruction())
                    .unwrap_or("instruction");
                let edit = labelled(ui, "Instruction:", |ui| {
                    ui.add(
                        egui::TextEdit::singleline(&mut instruction)
                            .hint_text(hint)
                            .desired_width(260.0),
                    )
                });
                if edit.changed() {
                    self.args.instruction = (!instruction.trim().is_empty()).then_some(instruction);
                }
            });
            ui.horizontal(|ui| {
                labelled(ui, "Episodes:", |ui| {
                    ui.add(egui::DragValue::new(&mut self.args.episodes).range(1..=1000))
                });
                let mut out = self.args.out.display().to_string();
                if labelled(ui, "Session folder:", |ui| {
                    ui.text_edit_singleline(&mut out)
                })
                .changed()
                {
                    self.args.out = PathBuf::from(out);
                }
                if ui.button("Browse folders…").clicked() {
                    self.open_picker(CollectPick::SessionFolder);
                }
                labelled(ui, "Episode time (s):", |ui| {
                    ui.add(egui::DragValue::new(&mut self.args.episode_time).range(1.0..=600.0))
                });
            });
        });
        ui.horizontal(|ui| {
            if ui
                .add_enabled(idle, egui::Button::new("Start session"))
                .clicked()
            {
                self.start();
            }
            let live = self.running();
            for (label, event) in [
                ("Next (N)", LifecycleEvent::Next),
                ("Re-record (R)", LifecycleEvent::ReRecord),
                ("Success (S)", LifecycleEvent::MarkSuccess),
                ("Failure (F)", LifecycleEvent::MarkFailure),
                ("Stop (Q)", LifecycleEvent::Stop),
            ] {
                if ui.add_enabled(live, egui::Button::new(label)).clicked() {
                    self.send(event);
                }
            }
            ui.label(format!("Phase: {}", self.phase));
        });
        if let Some(f) = &self.finished {
            ui.label(f);
        }
        if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::from_rgb(255, 90, 90), format!("Error: {e}"));
        }
    }

    fn episodes_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Episodes");
        let unhealthy = self.episodes.iter().filter(|e| !e.health.healthy).count();
        if unhealthy > 0 {
            ui.colored_label(
                egui::Color32::from_rgb(255, 170, 0),
                format!("Warning: {unhealthy} unhealthy recording(s): control rate low or frames dropped"),
            );
        }
        egui::Grid::new("collect_episode_list")
            .striped(true)
            .show(ui, |ui| {
                for h in ["#", "success", "s", "Hz", "drops", "health"] {
                    ui.strong(h);
                }
                ui.end_row();
                for e in &self.episodes {
                    ui.label(e.episode.to_string());
                    ui.label(if e.success { "yes" } else { "no" });
                    ui.label(format!("{:.1}", e.duration_s));
                    ui.label(format!("{:.1}", e.health.control_hz));
                    ui.label(e.health.dropped_frames.to_string());
                    if e.health.healthy {
                        ui.label("ok");
                    } else {
                        ui.colored_label(egui::Color32::from_rgb(255, 170, 0), "UNHEALTHY");
                    }
                    ui.end_row();
                }
            });
    }

    /// The plots' time span, seconds since the preview or the episode started; `None`
    /// before any tick.
    pub fn plot_span(&self) -> Option<(f64, f64)> {
        Some((self.history.front()?.0, self.history.back()?.0))
    }

    /// The cameras shown in the panels, in order.
    pub fn camera_names(&self) -> Vec<&str> {
        self.panels.iter().map(|p| p.name.as_str()).collect()
    }

    /// The latest frame of each camera, in the station's order.
    pub fn cameras(&self) -> &[CameraFrame] {
        &self.cameras
    }

    /// The followers as the 3D view poses them.
    pub fn arms(&self) -> &[ArmPose] {
        &self.arms
    }

    /// Points of the cloud in the 3D view.
    pub fn cloud_points(&self) -> usize {
        self.cloud.len()
    }

    /// The plots' time axis label.
    pub fn plot_time_label(&self) -> String {
        match self.plot_episode {
            Some(e) => format!("time since episode {e} started (s)"),
            None => "time since the preview started (s)".into(),
        }
    }

    /// Where the joint and gripper plots were drawn in the last frame (points): each plot's
    /// area, then their row with axes and labels.
    pub fn plot_rects(&self) -> &[egui::Rect] {
        &self.plot_rects
    }

    fn plots_ui(&mut self, ui: &mut egui::Ui) {
        use egui_plot::{Legend, Line, Plot, PlotPoints};
        let time = self.plot_time_label();
        let time = time.as_str();
        let gripper = self.station.arms.first().map(|a| a.gripper);
        let mut rects = Vec::new();
        let row = ui.horizontal(|ui| {
            let width = (ui.available_width() / 2.0 - 8.0).max(100.0);
            let joints = Plot::new("collect_joints")
                .legend(Legend::default())
                .x_axis_label(time)
                .y_axis_label("rad")
                .width(width)
                .height(120.0)
                .show(ui, |plot| {
                    for (j, name) in JOINT_NAMES.iter().enumerate().take(ARM_JOINTS) {
                        let pts: PlotPoints =
                            self.history.iter().map(|(t, q)| [*t, q[j]]).collect();
                        plot.line(Line::new(format!("{name} (rad)"), pts));
                    }
                });
            rects.push(joints.response.rect);
            let grip = Plot::new("collect_gripper")
                .legend(Legend::default())
                .x_axis_label(time)
                .width(width)
                .height(120.0)
                .show(ui, |plot| {
                    let pts: PlotPoints = self.history.iter().map(|(t, q)| [*t, q[6]]).collect();
                    plot.line(Line::new("gripper motor (rad)", pts));
                    if let Some(g) = gripper {
                        let pts: PlotPoints = self
                            .history
                            .iter()
                            .map(|(t, q)| [*t, g.follower_normalize(q[6])])
                            .collect();
                        plot.line(Line::new("gripper openness (0 closed, 1 open)", pts));
                    }
                });
            rects.push(grip.response.rect);
        });
        // With their axes, labels and legends.
        rects.push(row.response.rect);
        self.plot_rects = rects;
    }
}
