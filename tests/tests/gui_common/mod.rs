//! Shared set-up of the GUI tests: a kittest harness on wgpu (lavapipe here) with the 3D
//! view installed, a small simulated station, snapshot tolerances, waiting on background work.

#![allow(dead_code)]

use egui_kittest::{Harness, SnapshotOptions};
use geomvla_recorder::station::StationConfig;
use std::path::Path;
use std::time::{Duration, Instant};

/// The built-in station with 160×120 cameras (same fields of view), so tests stay fast.
pub const SMALL_STATION: &[(&str, &str)] = &[
    ("width = 640", "width = 160"),
    ("height = 480", "height = 120"),
    ("fx = 460.0", "fx = 115.0"),
    ("fy = 460.0", "fy = 115.0"),
    ("cx = 319.5", "cx = 79.5"),
    ("cy = 239.5", "cy = 59.5"),
];

/// The small station's TOML text.
pub fn small_station_toml() -> String {
    SMALL_STATION.iter().fold(
        geomvla_assets::ALOHA2_SIM_STATION.to_string(),
        |t, (a, b)| t.replace(a, b),
    )
}

/// The small station.
pub fn small_station() -> StationConfig {
    StationConfig::from_toml_str(&small_station_toml(), "small_station.toml", None).unwrap()
}

/// Writes the small station to `dir/station.toml` (for settings that take a file).
pub fn write_small_station(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("station.toml");
    std::fs::write(&p, small_station_toml()).unwrap();
    p
}

/// A harness drawing `state` with `app`, rendered by wgpu with the 3D view installed.
pub fn harness<'a, S>(
    size: [f32; 2],
    state: S,
    app: impl FnMut(&mut egui::Ui, &mut S) + 'a,
) -> Harness<'a, S> {
    harness_and_render_state(size, state, app).0
}

/// [`harness`], and its render state (to read the 3D view's draw counter).
pub fn harness_and_render_state<'a, S>(
    size: [f32; 2],
    state: S,
    app: impl FnMut(&mut egui::Ui, &mut S) + 'a,
) -> (Harness<'a, S>, egui_wgpu::RenderState) {
    harness_rendered_with(size, state, app, egui_wgpu::RendererOptions::PREDICTABLE)
}

/// [`harness_and_render_state`] with egui's renderer set up as eframe sets it up for a window
/// (the hardware's texture filtering and dithering), not for snapshots (filtering done in the
/// shader, so images match across GPUs): what a frame-rate benchmark must measure.
pub fn window_harness<'a, S>(
    size: [f32; 2],
    state: S,
    app: impl FnMut(&mut egui::Ui, &mut S) + 'a,
) -> (Harness<'a, S>, egui_wgpu::RenderState) {
    harness_rendered_with(size, state, app, egui_wgpu::RendererOptions::default())
}

fn harness_rendered_with<'a, S>(
    size: [f32; 2],
    state: S,
    app: impl FnMut(&mut egui::Ui, &mut S) + 'a,
    options: egui_wgpu::RendererOptions,
) -> (Harness<'a, S>, egui_wgpu::RenderState) {
    let rs =
        egui_kittest::wgpu::create_render_state(egui_kittest::wgpu::default_wgpu_setup(), options);
    geomvla_viewer::render3d::egui_view::install(&rs, 1);
    let h = Harness::builder()
        .with_size(size)
        .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(
            rs.clone(),
        ))
        .build_ui_state(app, state);
    (h, rs)
}

/// Goldens live in `tests/snapshots`; a pixel fails past kittest's default YIQ distance 0.6,
/// and at most 20 may fail (lavapipe renders identically run to run; the margin covers
/// other Mesa versions' rounding).
pub fn snapshot_options() -> SnapshotOptions {
    SnapshotOptions::new()
        .output_path(concat!(env!("CARGO_MANIFEST_DIR"), "/snapshots"))
        .threshold(0.6)
        .max_failed_pixels(20)
}

/// Steps the harness until `done` holds (background threads do the work), at most `timeout`.
pub fn step_until<S>(
    h: &mut Harness<'_, S>,
    timeout: Duration,
    what: &str,
    mut done: impl FnMut(&S) -> bool,
) {
    let start = Instant::now();
    while !done(h.state()) {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        h.step();
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let the UI settle on the result (layouts take a frame or two).
    h.run_steps(3);
}
