//! Frame times of the GUI's Debug screen at 1600×1000 under egui_kittest on wgpu (Mesa's
//! lavapipe where there is no GPU), on a scripted stack_blocks demonstration: idle (nothing
//! changes between frames) and orbiting the 3D view (the camera moves every frame); then
//! scrubbing a recorded episode of the built-in station (three 640×480 RGB-D cameras) one
//! step at a time, each step's frame decoded, lifted and shown before the next.
//!
//! Run: `cargo bench --profile dev -p geomvla-tests --bench gui_frames`
//!
//! A frame here is the UI pass plus kittest's render, which reads the 1600×1000 image back
//! from the GPU; a window presents it instead, so the figures are an upper bound on a window's
//! frame time. egui's renderer is set up as eframe sets it up for a window (the snapshot tests'
//! shader-side texture filtering would not be what a user's frame costs). Two floors follow:
//! a frame with nothing filled, and one panel filling the window, which every screen pays.

// A failed unwrap is this benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

#[path = "../tests/gui_common/mod.rs"]
mod gui_common;

use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use geomvla_app::frames::{FrameSource, Loaders};
use geomvla_app::gui::background;
use geomvla_app::gui::debug::DebugScreen;
use geomvla_recorder::sim::Task;
use geomvla_viewer::debug_frame::DebugFrame;
use geomvla_viewer::render3d::egui_view;
use geomvla_viewer::render3d::fixture::{resample_cloud, synthetic_prediction};
use geomvla_viewer::render3d::sim_frame::scripted_frame;
use gui_common::{small_station, step_until, window_harness};

const SIZE: [f32; 2] = [1600.0, 1000.0];
const FRAMES: usize = 30;

/// Frame times of `FRAMES` frames, each prepared by `before` and then stepped and rendered.
struct FrameTimes {
    /// Median and mean of the whole frame (ms).
    median: f64,
    mean: f64,
    /// Medians of its two parts: egui's pass (input, layout, the app's code)
    /// and kittest's render (tessellation, upload, rasterisation, read-back).
    ui_pass: f64,
    render: f64,
}

impl FrameTimes {
    fn print(&self, what: &str) {
        println!(
            "  {what}: median {:.1} ms ({:.0} fps), mean {:.1} ms; UI pass {:.1} ms, render {:.1} ms",
            self.median,
            1e3 / self.median,
            self.mean,
            self.ui_pass,
            self.render
        );
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_frames<S>(
    h: &mut Harness<'_, S>,
    mut before: impl FnMut(&mut Harness<'_, S>, usize),
) -> FrameTimes {
    let (mut ms, mut pass, mut render) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..FRAMES {
        before(h, i);
        let t = Instant::now();
        h.step();
        let stepped = Instant::now();
        h.render().unwrap();
        let done = Instant::now();
        ms.push((done - t).as_secs_f64() * 1e3);
        pass.push((stepped - t).as_secs_f64() * 1e3);
        render.push((done - stepped).as_secs_f64() * 1e3);
    }
    FrameTimes {
        mean: ms.iter().sum::<f64>() / ms.len() as f64,
        median: median(&mut ms),
        ui_pass: median(&mut pass),
        render: median(&mut render),
    }
}

/// Scrubs `STEPS` steps of a 4 s episode recorded on the built-in station: the time from each
/// seek to its frame on screen, and the episode frames shown per second.
fn scrub() {
    const STEPS: usize = 40;
    let dir = tempfile::tempdir().unwrap();
    let report = geomvla_app::commands::record::record(geomvla_app::recording::SessionOptions {
        seed: 1,
        episode_time: 4.0,
        fast: true,
        ..geomvla_app::recording::SessionOptions::scripted("stack_blocks", dir.path().join("s"))
    })
    .unwrap();
    let episode = dir.path().join("s").join(&report.episodes[0].file);
    let station = geomvla_recorder::station::StationConfig::builtin_sim().unwrap();
    let loaders = geomvla_app::gui::loaders(&station, geomvla_viewer::rerun_log::SinkSpec::Memory);
    let (mut h, _) = window_harness(SIZE, DebugScreen::new(station, loaders), |ui, s| s.ui(ui));
    background::unfill_panels(&h.ctx);
    h.step();
    h.state_mut().episode_path = episode.display().to_string();
    h.get_by_label("Open episode").click();
    step_until(&mut h, Duration::from_secs(120), "the episode", |s| {
        !s.busy() && s.frame().is_some()
    });
    let points = h.state().frame().map_or(0, |f| f.cloud.len());
    let mut ms = Vec::with_capacity(STEPS);
    let (mut read, mut scene) = (Vec::with_capacity(STEPS), Vec::with_capacity(STEPS));
    let mut ui_frames = 0;
    let start = Instant::now();
    for i in 1..=STEPS {
        let t = Instant::now();
        h.state_mut().seek(i);
        loop {
            h.step();
            h.render().unwrap();
            ui_frames += 1;
            if h.state().frame().is_some_and(|f| f.frame == i as u64) {
                break;
            }
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "step {i} never shown"
            );
        }
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        let (r, s) = h.state().read_and_scene_ms();
        read.push(r);
        scene.push(s);
    }
    let total = start.elapsed().as_secs_f64();
    println!(
        "    of which: frame read {:.1} ms, 3D scene build {:.1} ms (medians)",
        median(&mut read),
        median(&mut scene)
    );
    println!(
        "  scrubbing a recorded episode (3 cameras 640×480, {points} cloud points): {:.1} steps/s, \
         median {:.1} ms from seek to shown, {:.1} UI frames per step",
        STEPS as f64 / total,
        median(&mut ms),
        ui_frames as f64 / STEPS as f64
    );
}

/// The floors under every screen at this size: a frame with one label and nothing filled
/// (kittest clears the target), then the same with one panel filling the window, as every
/// screen has (egui shades each of its pixels), then that panel unfilled, as the app's window
/// leaves it (its background is the clear colour).
fn floors() {
    for (what, panel, unfilled) in [
        ("one label, nothing filled", false, false),
        ("one panel filling the window", true, false),
        ("one panel, unfilled as in a window", true, true),
    ] {
        let (mut h, _) = window_harness(SIZE, (), move |ui, _| {
            if panel {
                egui::CentralPanel::default().show(ui, |ui| ui.label("a label"));
            } else {
                ui.label("a label");
            }
        });
        if unfilled {
            background::unfill_panels(&h.ctx);
        }
        h.run_steps(3);
        time_frames(&mut h, |_, _| ()).print(&format!("floor, {what}"));
    }
}

/// Frame times while the 3D view is dragged sideways, 4 points a frame (it orbits).
fn orbit(h: &mut Harness<'_, DebugScreen>) -> FrameTimes {
    let centre = egui::pos2(SIZE[0] / 2.0, SIZE[1] / 2.0 - 100.0);
    h.drag_at(centre);
    let orbiting = time_frames(h, |h, i| {
        h.hover_at(centre + egui::vec2(4.0 * (i + 1) as f32, 0.0));
    });
    h.drop_at(centre + egui::vec2(4.0 * (FRAMES + 1) as f32, 0.0));
    orbiting
}

/// One frame of the built-in station with its cloud resampled to 100 000 points and a
/// synthetic prediction of 400 anchors × 16 steps (the render3d bench's scene).
struct BigFrame(DebugFrame);

impl FrameSource for BigFrame {
    fn describe(&self) -> String {
        "100 000 points, 400 × 16 trajectories".into()
    }
    fn len(&self) -> usize {
        1
    }
    fn frame(&mut self, _: usize) -> Result<DebugFrame, String> {
        Ok(self.0.clone())
    }
}

/// Orbiting the Debug screen's 3D view over [`BigFrame`]: each frame moves the camera, so
/// the view draws its point budget's preview.
fn orbit_big_cloud() {
    let station = geomvla_recorder::station::StationConfig::builtin_sim().unwrap();
    let mut frame = scripted_frame(&station, Task::StackBlocks, 0, 60, 1).unwrap();
    frame.cloud = resample_cloud(&frame.cloud, 100_000);
    frame.prediction = Some(synthetic_prediction(&frame, 16, 0));
    let mut screen = DebugScreen::new(station, Loaders::default());
    screen.attach(Box::new(BigFrame(frame)), false);
    let (mut h, rs) = window_harness(SIZE, screen, |ui, s| s.ui(ui));
    background::unfill_panels(&h.ctx);
    step_until(&mut h, Duration::from_secs(120), "the big frame", |s| {
        !s.busy() && s.frame().is_some()
    });
    h.run_steps(3);
    let previews = egui_view::preview_draws(&rs);
    let orbiting = orbit(&mut h);
    orbiting.print("orbiting over 100 000 points and 400 × 16 trajectories");
    println!(
        "    point-budget previews in those {FRAMES} frames: {}",
        egui_view::preview_draws(&rs) - previews
    );
}

fn main() {
    let mut screen = DebugScreen::new(small_station(), Loaders::default());
    screen.sim_seed = 1;
    let (mut h, rs) = window_harness(SIZE, screen, |ui, s| s.ui(ui));
    h.step();
    h.get_by_label("Run").click();
    step_until(&mut h, Duration::from_secs(120), "the first frame", |s| {
        !s.busy() && s.frame().is_some()
    });
    h.run_steps(3);
    let points = h.state().frame().map_or(0, |f| f.cloud.len());
    println!(
        "Debug screen {}×{}, scripted stack_blocks (seed 1), {points} cloud points, {FRAMES} frames each",
        SIZE[0], SIZE[1]
    );
    time_frames(&mut h, |_, _| ()).print("idle, panels filled (egui's default)");
    // From here on as the app's window draws: panels unfilled, the background cleared.
    background::unfill_panels(&h.ctx);
    h.run_steps(2);
    let draws = egui_view::draws(&rs);
    time_frames(&mut h, |_, _| ()).print("idle");
    println!(
        "    3D scene draws in those {FRAMES} frames: {}",
        egui_view::draws(&rs) - draws
    );
    let orbiting = orbit(&mut h);
    orbiting.print("orbiting");
    orbit_big_cloud();
    floors();
    scrub();
}
