//! Simulated station speed: the arm stepped at 50 Hz with the scripted expert, and the three
//! 640×480 RGB-D cameras rendered at 30 Hz, on one thread.
//!
//! `cargo bench --profile dev -p geomvla-recorder --bench sim_station`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::{ScriptedExpert, SimWorld, StationCameras, Task, camera_due};
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_recorder::station::leader_to_follower;
use std::time::{Duration, Instant};

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let station = StationConfig::builtin_sim().expect("built-in station");
    let (control_hz, camera_hz) = (station.control_hz, station.camera_hz);
    let mut step_ms = Vec::new();
    let mut render_ms = Vec::new();
    let mut sim_seconds = 0.0;
    let mut busy = Duration::ZERO;
    let mut frame = RgbdFrame::default();
    for (task, seed) in [
        (Task::PlaceBottles, 0),
        (Task::StackBlocks, 1),
        (Task::InsertMarker, 2),
    ] {
        let mut world = SimWorld::new(station.clone(), task.layout(seed));
        let mut expert = ScriptedExpert::new(task, &world, 0);
        let mut cams = StationCameras::new(&world).expect("meshes");
        let gripper = station.arms[0].gripper;
        let mut step = 0;
        loop {
            let t = Instant::now();
            let Some(leader) = expert.next_action(&world) else {
                break;
            };
            world.command(0, &leader_to_follower(&leader, &gripper));
            world.step();
            let dt = t.elapsed();
            busy += dt;
            step_ms.push(dt.as_secs_f64() * 1e3);
            step += 1;
            if camera_due(step, control_hz, camera_hz) {
                for c in 0..world.station.cameras.len() {
                    let t = Instant::now();
                    cams.render_into(&world, c, &mut frame).expect("render");
                    let dt = t.elapsed();
                    busy += dt;
                    render_ms.push(dt.as_secs_f64() * 1e3);
                }
            }
        }
        sim_seconds += step as f64 / control_hz;
    }
    let (n_steps, n_frames) = (step_ms.len(), render_ms.len());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (sm, rm) = (mean(&step_ms), mean(&render_ms));
    println!(
        "simulated {sim_seconds:.1} s: {n_steps} control ticks at {control_hz} Hz, {n_frames} camera frames (3 cameras at {camera_hz} Hz, 640x480)"
    );
    println!(
        "sim step (expert + IK + world):  mean {sm:.3} ms  p99 {:.3} ms",
        percentile(&mut step_ms, 0.99)
    );
    println!(
        "camera frame (colour+depth+ids): mean {rm:.3} ms  p99 {:.3} ms",
        percentile(&mut render_ms, 0.99)
    );
    let load = busy.as_secs_f64() / sim_seconds;
    println!(
        "one thread is busy {:.1} % of real time ({:.1}x faster than real time)",
        load * 100.0,
        1.0 / load
    );
}
