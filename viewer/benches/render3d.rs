//! The 3D view's cost on this machine's adapter (lavapipe on a CPU-only box): a 100 k-point
//! cloud with 400 anchors × 16 future steps, at the GUI's size, and one headless snapshot.
//!
//! `cargo bench --profile dev -p geomvla-viewer --bench render3d`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::Task;
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::render3d::fixture::{resample_cloud, synthetic_prediction};
use geomvla_viewer::render3d::renderer::POINT_BUDGET;
use geomvla_viewer::render3d::sim_frame::scripted_frame;
use geomvla_viewer::render3d::snapshot::SNAPSHOT_SIZE;
use geomvla_viewer::render3d::{Gpu, Layers, OffscreenRenderer, OrbitCamera, Scene3d, Snapshotter};
use std::time::Instant;

const CLOUD_POINTS: usize = 100_000;
const HORIZON: usize = 16;
/// The Debug screen's 3D view at a typical window size (physical pixels).
const VIEW: (u32, u32) = (1280, 800);
const ITERATIONS: usize = 20;

/// Median and worst of `f` over `n` runs, milliseconds.
fn time(n: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut ms: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    (ms[n / 2], ms[n - 1])
}

fn main() {
    let station = StationConfig::builtin_sim().expect("built-in station");
    let mut frame = scripted_frame(&station, Task::StackBlocks, 0, 60, 1).expect("sim frame");
    frame.cloud = resample_cloud(&frame.cloud, CLOUD_POINTS);
    frame.prediction = Some(synthetic_prediction(&frame, HORIZON, 0));
    let p = frame.prediction.as_ref().unwrap();
    println!(
        "scene: {} cloud points, {} anchors × {} future steps, {} tokens",
        frame.cloud.len(),
        p.anchors.len(),
        p.trajectories[0].len() - 1,
        p.tokens.len()
    );
    let gpu = Gpu::headless().expect("wgpu adapter");
    println!("adapter: {}", gpu.describe());

    let layers = Layers::default();
    let (build, build_max) = time(ITERATIONS, || {
        std::hint::black_box(Scene3d::from_frame(&frame, &layers));
    });
    let scene = Scene3d::from_frame(&frame, &layers);
    println!(
        "scene build (CPU): median {build:.2} ms, worst {build_max:.2} ms ({} triangles, {} line segments)",
        scene.triangles.len() / 3,
        scene.lines.len() / 2
    );

    let mut r = OffscreenRenderer::new(gpu, VIEW.0, VIEW.1);
    let mut orbit = OrbitCamera::station_default();
    r.render(&scene, &orbit.camera()).expect("warm-up");
    let (render, render_max) = time(ITERATIONS, || {
        orbit.orbit(3.0, 0.0);
        r.render(&scene, &orbit.camera()).expect("render");
    });
    println!(
        "3D view frame {}×{} (upload + draw + readback): median {render:.1} ms, worst {render_max:.1} ms",
        VIEW.0, VIEW.1
    );
    println!(
        "Debug screen frame while scrubbing (scene build + frame): ≈ {:.1} ms median",
        build + render
    );
    r.render(&scene, &orbit.camera()).expect("upload");
    let (redraw, redraw_max) = time(ITERATIONS, || {
        orbit.orbit(3.0, 0.0);
        r.redraw(&orbit.camera()).expect("redraw");
    });
    println!(
        "Debug screen frame while orbiting (scene stays uploaded, draw only, no readback): median {redraw:.1} ms, worst {redraw_max:.1} ms"
    );
    let (preview, preview_max) = time(ITERATIONS, || {
        orbit.orbit(3.0, 0.0);
        r.redraw_preview(&orbit.camera()).expect("redraw");
    });
    println!(
        "  the same with the point budget (at most {POINT_BUDGET} points, what the GUI draws while the camera moves): median {preview:.1} ms, worst {preview_max:.1} ms"
    );
    for (what, layers) in [
        (
            "without the cloud",
            Layers {
                cloud: false,
                ..Layers::default()
            },
        ),
        (
            "without trajectories",
            Layers {
                trajectories: false,
                ..Layers::default()
            },
        ),
    ] {
        let part = Scene3d::from_frame(&frame, &layers);
        let (ms, _) = time(ITERATIONS, || {
            r.render(&part, &orbit.camera()).expect("render");
        });
        println!("  same frame {what}: median {ms:.1} ms");
    }

    let t = Instant::now();
    let mut snap = Snapshotter::new(SNAPSHOT_SIZE.0, SNAPSHOT_SIZE.1).expect("snapshotter");
    println!(
        "snapshotter start-up (adapter, device, pipelines): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let views = snap.views(&frame).expect("warm-up");
    let n = views.len();
    let (vw, vh) = SNAPSHOT_SIZE;
    let (all_views, all_views_max) = time(5, || {
        std::hint::black_box(snap.views(&frame).expect("views"));
    });
    let dir = std::env::temp_dir().join(format!("geomvla-render3d-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let png = dir.join("view.png");
    let (encode, _) = time(5, || views[0].1.save(&png).expect("png"));
    let per_image = all_views / n as f64;
    println!(
        "one headless snapshot image {vw}×{vh}: scene build + render + readback {per_image:.1} ms (worst {:.1}) + PNG {encode:.1} ms = {:.1} ms (target ≤ 200 ms)",
        all_views_max / n as f64,
        per_image + encode
    );
    let (write, _) = time(3, || {
        snap.write(&frame, &dir).expect("snapshot");
    });
    println!(
        "write_snapshots ({n} views + {} camera PNGs): {write:.1} ms",
        2 * frame.cameras.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
