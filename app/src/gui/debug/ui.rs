//! Drawing the Debug screen: the source bar, the side panel (layers, policy, timings), the
//! timeline with the camera panels, the 3D view, and the keys (space, arrows).

use super::{DebugScreen, PLAY_FPS, PickTarget};

/// A checkpoint field with its load and browse buttons (`labels`: field, load, browse; load
/// only when `can_load`): whether each button was clicked.
fn checkpoint_row(
    ui: &mut egui::Ui,
    labels: [&str; 3],
    path: &mut String,
    hint: &str,
    can_load: bool,
) -> (bool, bool) {
    labelled(ui, labels[0], |ui| {
        ui.add(egui::TextEdit::singleline(path).hint_text(hint))
    });
    let load = ui
        .add_enabled(can_load, egui::Button::new(labels[1]))
        .clicked();
    (load, ui.button(labels[2]).clicked())
}

/// The trajectories of the anchors on the body picked in "Trajectories starting on".
const PICKED_BODY_COLOR: egui::Color32 = egui::Color32::from_rgb(255, 230, 90);
use crate::gui::labelled;
use crate::gui::panels::show_row;
use geomvla_recorder::sim::Task;
use geomvla_viewer::action_error::action_error;
use geomvla_viewer::anchor_bodies::anchors_by_body;
use geomvla_viewer::prediction_compare::{chunk_spread, instruction_shift, shift};
use geomvla_viewer::render3d::anchor_pick::{anchor_at, anchor_motion};
use geomvla_viewer::render3d::scene::{
    OTHER_INSTRUCTION_COLOR, RESAMPLED_COLOR, SECOND_CHECKPOINT_COLOR,
};

/// A menu of `paths` (newest first), shown when there are any; the path picked.
fn recent_menu(ui: &mut egui::Ui, title: &str, paths: &[std::path::PathBuf]) -> Option<String> {
    if paths.is_empty() {
        return None;
    }
    let mut picked = None;
    ui.menu_button(title, |ui| {
        for p in paths {
            let text = p.display().to_string();
            if ui.button(&text).clicked() {
                picked = Some(text);
                ui.close();
            }
        }
    });
    picked
}

fn color(c: [u8; 3]) -> egui::Color32 {
    egui::Color32::from_rgb(c[0], c[1], c[2])
}

impl DebugScreen {
    /// Draws the screen.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let dropped: Vec<std::path::PathBuf> = ui.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .collect()
        });
        for path in dropped {
            self.open_dropped(&path);
        }
        self.show_picker(ui.ctx());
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
        // Arrow keys seek before the frame is asked for, so it shows in this pass.
        self.keys(ui);
        self.request_frame();
        self.rebuild_scene(ui.ctx());
        if self.busy() || self.playing || self.live {
            ui.ctx().request_repaint();
        }

        egui::Panel::top("debug_sources").show(ui, |ui| self.sources_ui(ui));
        egui::Panel::left("debug_side").show(ui, |ui| self.side_ui(ui));
        egui::Panel::bottom("debug_timeline").show(ui, |ui| self.timeline_ui(ui));
        egui::CentralPanel::default().show(ui, |ui| {
            if self.frame.is_some() {
                let response = self.view.show(ui);
                self.question_anchor(ui, &response);
            } else {
                ui.centered_and_justified(|ui| {
                    ui.label("Run a simulated episode or open an episode to see it in 3D.");
                });
            }
        });
        // The timeline moved in this pass: ask for its frame now, drawn by the next pass.
        if self.loaded.is_some() && self.shown != Some(self.index) {
            self.request_frame();
            ui.ctx().request_repaint();
        }
    }

    /// The anchor under the pointer (or clicked) in the 3D view: its trajectory drawn on top
    /// in white; the side panel says where it starts, ends and how far it moves.
    fn question_anchor(&mut self, ui: &egui::Ui, response: &egui::Response) {
        let rect = response.rect;
        self.view_rect = Some(rect);
        // The frame is shared (`Arc`): held here without copying its prediction.
        let frame = self.frame.clone();
        let Some(p) = frame.as_ref().and_then(|f| f.prediction.as_ref()) else {
            self.hovered_anchor = None;
            return;
        };
        let camera = self.view.camera.camera();
        let (w, h) = (
            rect.width().round().max(1.0) as u32,
            rect.height().round().max(1.0) as u32,
        );
        let pointer = response
            .hover_pos()
            .map(|q| [(q.x - rect.left()) as f64, (q.y - rect.top()) as f64]);
        self.hovered_anchor = pointer.and_then(|q| anchor_at(p, &camera, w, h, q, 8.0));
        if response.clicked() {
            self.picked_anchor = self.hovered_anchor;
        }
        let painter = ui.painter_at(rect);
        let draw = |t: &[[f32; 3]], width: f32, color: egui::Color32| {
            let points: Vec<egui::Pos2> = t
                .iter()
                .filter_map(|q| {
                    let q = nalgebra::Point3::new(q[0] as f64, q[1] as f64, q[2] as f64);
                    camera.project(&q, w, h)
                })
                .map(|s| rect.left_top() + egui::vec2(s[0] as f32, s[1] as f32))
                .collect();
            if let Some(start) = points.first() {
                painter.circle_filled(*start, width + 1.0, color);
            }
            painter.add(egui::Shape::line(points, egui::Stroke::new(width, color)));
        };
        if let Some(name) = &self.picked_body
            && let Some(f) = frame.as_ref()
        {
            let groups = anchors_by_body(f, p);
            for i in groups
                .iter()
                .filter(|g| &g.name == name)
                .flat_map(|g| &g.anchors)
            {
                draw(&p.trajectories[*i], 2.0, PICKED_BODY_COLOR);
            }
        }
        if let Some(t) = self
            .hovered_anchor
            .or(self.picked_anchor)
            .and_then(|i| p.trajectories.get(i))
        {
            draw(t, 3.0, egui::Color32::WHITE);
        }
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
                if ui.button("Browse episodes…").clicked() {
                    self.open_picker(PickTarget::Episode);
                }
                if let Some(p) = recent_menu(ui, "Recent episodes", &self.recent.episodes) {
                    self.episode_path = p;
                    self.open_episode();
                }
            });
        }
        if self.loaders.load_policy.is_some() {
            ui.horizontal(|ui| {
                let (load, browse) = checkpoint_row(
                    ui,
                    ["Checkpoint:", "Load checkpoint", "Browse checkpoints…"],
                    &mut self.checkpoint_path,
                    "checkpoint directory (empty: built-in)",
                    self.policy_job.is_none(),
                );
                if load {
                    self.load_policy();
                }
                if browse {
                    self.open_picker(PickTarget::Checkpoint);
                }
                if let Some(p) = recent_menu(ui, "Recent checkpoints", &self.recent.checkpoints) {
                    self.checkpoint_path = p;
                    self.load_policy();
                }
            });
            ui.horizontal(|ui| {
                let field = labelled(ui, "Compare with instruction:", |ui| {
                    ui.add(
                        egui::TextEdit::singleline(&mut self.other_instruction)
                            .hint_text("another instruction (empty: none)"),
                    )
                });
                let entered = field.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter));
                if ui.button("Ask").clicked() || entered {
                    self.compare_instruction();
                }
                ui.separator();
                let seed = labelled(ui, "policy seed", |ui| {
                    ui.add(egui::DragValue::new(&mut self.policy_seed))
                });
                let samples = labelled(ui, "samples", |ui| {
                    ui.add(egui::DragValue::new(&mut self.policy_samples).range(1..=16))
                })
                .on_hover_text("sample the chunk with this many seeds to see its spread");
                if seed.changed() {
                    self.errors.clear();
                }
                if seed.changed() || samples.changed() {
                    self.shown = None;
                }
            });
            ui.horizontal(|ui| {
                let (load, browse) = checkpoint_row(
                    ui,
                    ["Second checkpoint:", "Load second checkpoint", "Browse…"],
                    &mut self.second_checkpoint_path,
                    "another checkpoint to compare (empty: built-in)",
                    self.second_job.is_none(),
                );
                if load {
                    self.load_second_policy();
                }
                if browse {
                    self.open_picker(PickTarget::SecondCheckpoint);
                }
                if self.second_name.is_some() && ui.button("Drop second").clicked() {
                    self.drop_second_policy();
                }
            });
        }
        if let Some(j) = &self.open_job {
            j.show(ui);
        }
        if let Some(j) = &self.policy_job {
            j.show(ui);
        }
        if let Some(j) = &self.second_job {
            j.show(ui);
        }
        if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::from_rgb(255, 90, 90), format!("Error: {e}"));
        }
        if let Some(s) = &self.status {
            ui.label(s);
        }
    }

    /// Trajectories picked by the object they start on (simulated cameras' body ids): a
    /// list of the bodies the anchors start on, and how far the picked one's anchors move.
    fn body_pick_ui(&mut self, ui: &mut egui::Ui) {
        let frame = self.frame.clone();
        let Some((f, p)) = frame
            .as_ref()
            .and_then(|f| Some((f, f.prediction.as_ref()?)))
        else {
            return;
        };
        let groups = anchors_by_body(f, p);
        if groups.is_empty() {
            return;
        }
        let shown = self.picked_body.clone().unwrap_or_else(|| "none".into());
        labelled(ui, "Trajectories starting on:", |ui| {
            egui::ComboBox::from_id_salt("debug_body_pick")
                .selected_text(shown)
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut self.picked_body, None, "none");
                    for g in &groups {
                        ui.selectable_value(
                            &mut self.picked_body,
                            Some(g.name.clone()),
                            format!("{} ({} anchors)", g.name, g.anchors.len()),
                        );
                    }
                })
                .response
        });
        let Some(g) = self
            .picked_body
            .as_ref()
            .and_then(|name| groups.iter().find(|g| &g.name == name))
        else {
            if let Some(name) = &self.picked_body {
                ui.label(format!("no anchor starts on {name} in this frame"));
            }
            return;
        };
        let moves: Vec<f64> = g
            .anchors
            .iter()
            .filter_map(|&i| anchor_motion(p, i))
            .map(|m| m.displacement_m * 1e3)
            .collect();
        let mean = moves.iter().sum::<f64>() / moves.len().max(1) as f64;
        let largest = moves.iter().copied().fold(0.0, f64::max);
        ui.label(format!(
            "{}: {} anchors, moving {mean:.1} mm on average, {largest:.1} mm at most",
            g.name,
            g.anchors.len()
        ));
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
        self.body_pick_ui(ui);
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
            if let Some((i, m)) = self
                .hovered_anchor
                .or(self.picked_anchor)
                .and_then(|i| Some((i, anchor_motion(f.prediction.as_ref()?, i)?)))
            {
                let grid = f.prediction.as_ref().map_or(20, |p| {
                    (p.anchors.len() as f64).sqrt().round().max(1.0) as usize
                });
                ui.label(format!(
                    "anchor {i} (row {}, column {}): from ({:.3}, {:.3}, {:.3}) to ({:.3}, {:.3}, {:.3}) m, \
                     moves {:.1} mm{}",
                    i / grid,
                    i % grid,
                    m.start[0],
                    m.start[1],
                    m.start[2],
                    m.end[0],
                    m.end[1],
                    m.end[2],
                    m.displacement_m * 1e3,
                    if self.picked_anchor == Some(i) { " (picked; click elsewhere to drop)" } else { "" }
                ));
            }
            if let Some(s) = chunk_spread(f) {
                ui.colored_label(
                    color(RESAMPLED_COLOR),
                    format!(
                        "{} samples: chunk ends spread {:.1} mm (RMS)",
                        s.samples,
                        s.last_step_m * 1e3
                    ),
                );
            }
            for a in f.alternatives.iter().filter(|a| a.checkpoint.is_some()) {
                let main = f.prediction.as_ref();
                let moved = main.map(|m| shift(m, &a.prediction));
                let error = action_error(&a.prediction.actions, &f.recorded_future);
                ui.colored_label(
                    color(SECOND_CHECKPOINT_COLOR),
                    format!(
                        "second: {}{}{}",
                        a.checkpoint.as_deref().unwrap_or_default(),
                        error.map_or(String::new(), |e| format!(
                            "\naction error {:.1} mm · {:.1}° · gripper {:.2}",
                            e.translation_m * 1e3,
                            e.rotation_deg,
                            e.gripper
                        )),
                        moved.map_or(String::new(), |s| format!(
                            "\ntrajectory ends {:.1} mm, chunk end {:.1} mm from the first's",
                            s.endpoint_m * 1e3,
                            s.chunk_end_m * 1e3
                        )),
                    ),
                );
            }
            if let Some((text, s)) = instruction_shift(f) {
                ui.colored_label(
                    color(OTHER_INSTRUCTION_COLOR),
                    format!(
                        "\u{201c}{text}\u{201d}: trajectory ends move {:.1} mm, the chunk's end {:.1} mm",
                        s.endpoint_m * 1e3,
                        s.chunk_end_m * 1e3
                    ),
                );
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

    /// Each query's action error along the timeline; a click jumps to the nearest queried
    /// frame.
    fn error_plot(&mut self, ui: &mut egui::Ui) {
        use egui_plot::{Line, Plot, PlotPoints, Points, VLine};
        let points: Vec<[f64; 2]> = self.errors.iter().map(|(i, e)| [*i as f64, *e]).collect();
        let response = Plot::new("debug_action_error")
            .height(90.0)
            .x_axis_label("frame")
            .y_axis_label("action error (mm)")
            .allow_drag(false)
            .allow_zoom(false)
            .allow_scroll(false)
            .show(ui, |plot| {
                plot.line(Line::new(
                    "action error (mm)",
                    PlotPoints::from(points.clone()),
                ));
                plot.points(Points::new("queries", PlotPoints::from(points)).radius(2.0));
                plot.vline(VLine::new("frame on screen", self.index as f64));
                plot.response()
                    .clicked()
                    .then(|| plot.pointer_coordinate())
                    .flatten()
            });
        self.error_plot_rect = Some(response.response.rect);
        if let Some(at) = response.inner
            && let Some((&i, _)) = self.errors.iter().min_by(|a, b| {
                (*a.0 as f64 - at.x)
                    .abs()
                    .total_cmp(&(*b.0 as f64 - at.x).abs())
            })
        {
            self.seek(i);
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
            if self.policy_name.is_some()
                && ui
                    .add_enabled(has && !self.busy(), egui::Button::new("Sweep action error"))
                    .on_hover_text("query every frame and plot each query's action error")
                    .clicked()
            {
                self.sweep_errors();
            }
        });
        if let Some(j) = &self.sweep_job {
            j.show(ui);
        }
        // One point is not a curve yet.
        if self.errors.len() > 1 {
            self.error_plot(ui);
        }
        if !self.panels.is_empty() {
            show_row(ui, &self.panels, 160.0);
        }
    }
}
