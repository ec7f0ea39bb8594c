//! Depth-to-colour registration per frame at 640×480 (it runs on the camera thread, inside
//! the 33 ms frame period at 30 fps): the real station's front camera (a D435-class depth
//! sensor 15 mm beside its colour imager, different focal lengths) and its wrist D405
//! (depth and colour from one imager), on a tabletop-like depth image with steps.
//!
//! `cargo bench --profile dev -p geomvla-recorder --bench depth_registration`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Instant;

use geomvla_recorder::devices::cameras::registration::DepthRegistration;
use geomvla_recorder::station::StationConfig;

const FRAMES: usize = 30;

/// A table at 0.9–1.1 m (tilted away from the camera), with 5 cm boxes standing on it.
fn depth_image(width: usize, height: usize) -> Vec<u16> {
    (0..height)
        .flat_map(|v| {
            (0..width).map(move |u| {
                let table = 1100.0 - 200.0 * v as f64 / height as f64;
                let on_box = (u / 80) % 2 == 1 && (v / 60) % 2 == 1;
                (if on_box { table - 50.0 } else { table }) as u16
            })
        })
        .collect()
}

fn main() {
    let station = StationConfig::from_toml_str(
        geomvla_assets::ALOHA2_REAL_STATION,
        "assets/station/aloha2_real.toml",
        None,
    )
    .unwrap();
    println!("camera   depth → colour      median ms   max ms   valid colour pixels");
    for name in ["front", "wrist"] {
        let cam = station.camera(name).unwrap();
        let sensor = cam.depth_sensor.unwrap();
        let reg = DepthRegistration {
            depth: sensor.intrinsics,
            color: cam.intrinsics,
            t_color_depth: sensor.t_color_depth,
        };
        let d = &sensor.intrinsics;
        let depth = depth_image(d.width as usize, d.height as usize);
        let mut times = Vec::with_capacity(FRAMES);
        let mut valid = 0;
        for _ in 0..FRAMES {
            let t = Instant::now();
            let out = reg.register(&depth).unwrap();
            times.push(t.elapsed().as_secs_f64() * 1e3);
            valid = out.iter().filter(|&&v| v != 0).count();
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{name:8} {}×{} → {}×{}    {:8.2}  {:7.2}   {:.1} %",
            d.width,
            d.height,
            cam.intrinsics.width,
            cam.intrinsics.height,
            times[FRAMES / 2],
            times[FRAMES - 1],
            100.0 * valid as f64 / cam.intrinsics.pixel_count() as f64
        );
    }
}
