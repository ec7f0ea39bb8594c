//! Benchmark of the CPU RGB-D renderer on a representative station scene: a 1 × 0.6 m table,
//! 12 objects (cups, cylinders, boxes, spheres with 32 segments), 12 robot-link boxes and
//! cylinders, seen by three 640×480 cameras (front and back elevated ~1 m away, wrist 15 cm
//! above the objects). Single thread. Run:
//! `cargo bench --profile dev -p geomvla-recorder --bench render`

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::time::Instant;

use geomvla_recorder::sim::raster::{Mesh, Rasterizer, RenderItem, RenderSettings, depth_colormap};
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_recorder::station::pinhole::CameraIntrinsics;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, z])),
    )
}

/// Time this thread has spent on a CPU (ns), from Linux `/proc/thread-self/schedstat`; the
/// machine running the benchmark may be shared, so wall time alone overstates the cost.
fn on_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

fn main() {
    let seg = 32;
    let meshes = [
        Mesh::cuboid(Vector3::new(0.5, 0.3, 0.02)).unwrap(), // 0 table top
        Mesh::cup(0.04, 0.1, 0.004, seg).unwrap(),           // 1 cup
        Mesh::cylinder(0.03, 0.06, seg).unwrap(),            // 2 can
        Mesh::cuboid(Vector3::new(0.03, 0.05, 0.025)).unwrap(), // 3 block
        Mesh::sphere(0.035, seg).unwrap(),                   // 4 ball
        Mesh::cuboid(Vector3::new(0.04, 0.04, 0.06)).unwrap(), // 5 link box
        Mesh::cylinder(0.025, 0.12, seg).unwrap(),           // 6 link cylinder
        Mesh::cuboid(Vector3::new(0.01, 0.02, 0.04)).unwrap(), // 7 finger
    ];
    let mut placed: Vec<(usize, Isometry3<f64>, [u8; 3])> =
        vec![(0, Isometry3::translation(0.0, 0.0, -0.02), [150, 110, 70])];
    // 12 objects spread over the table.
    let objects = [1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 4, 4];
    for (i, &m) in objects.iter().enumerate() {
        let x = -0.35 + 0.14 * (i % 6) as f64;
        let y = if i < 6 { -0.1 } else { 0.1 };
        let z = match m {
            2 => 0.06,
            3 => 0.025,
            4 => 0.035,
            _ => 0.0,
        };
        let yaw = 0.4 * i as f64;
        let color = [
            (40 + 17 * i) as u8,
            (200 - 13 * i) as u8,
            (90 + 11 * i) as u8,
        ];
        placed.push((
            m,
            Isometry3::new(Vector3::new(x, y, z), Vector3::z() * yaw),
            color,
        ));
    }
    // Two arms of 6 links each (base, shoulder, upper arm, forearm, wrist, finger) reaching
    // over the table from both sides.
    for side in [-1.0, 1.0] {
        let links = [
            (5, Vector3::new(0.55 * side, 0.0, 0.06), Vector3::zeros()),
            (6, Vector3::new(0.5 * side, 0.0, 0.2), Vector3::zeros()),
            (
                6,
                Vector3::new(0.4 * side, 0.0, 0.32),
                Vector3::y() * 1.2 * side,
            ),
            (5, Vector3::new(0.28 * side, 0.0, 0.33), Vector3::y() * 0.5),
            (
                6,
                Vector3::new(0.2 * side, 0.0, 0.28),
                Vector3::y() * 2.0 * side,
            ),
            (7, Vector3::new(0.12 * side, 0.02, 0.22), Vector3::zeros()),
        ];
        for (m, t, r) in links {
            placed.push((m, Isometry3::new(t, r), [90, 90, 100]));
        }
    }
    let items: Vec<RenderItem> = placed
        .iter()
        .enumerate()
        .map(|(i, &(m, t, color))| RenderItem {
            mesh: &meshes[m],
            t_base_body: t,
            color,
            body_id: i as u16 + 1,
        })
        .collect();
    let triangles: usize = items.iter().map(|it| it.mesh.triangles().len()).sum();

    let elevated = CameraIntrinsics {
        fx: 460.0,
        fy: 460.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
        depth_min: 0.1,
        depth_max: 3.0,
    };
    let wrist_k = CameraIntrinsics {
        fx: 380.0,
        fy: 380.0,
        depth_min: 0.07,
        ..elevated
    };
    let target = Point3::new(0.0, 0.0, 0.05);
    let cameras = [
        (
            "front",
            elevated,
            look_at(Point3::new(0.0, -0.85, 0.55), target, Vector3::z()),
        ),
        (
            "back",
            elevated,
            look_at(Point3::new(0.0, 0.85, 0.55), target, Vector3::z()),
        ),
        (
            "wrist",
            wrist_k,
            look_at(
                Point3::new(-0.2, -0.05, 0.25),
                Point3::new(-0.22, -0.03, 0.0),
                Vector3::x(),
            ),
        ),
    ];

    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    let mut frames: Vec<RgbdFrame> = cameras
        .iter()
        .map(|(name, k, t)| raster.render(&items, k, t, name, 0).unwrap())
        .collect();
    println!(
        "scene: {} items, {triangles} triangles, 3 cameras 640x480",
        items.len()
    );
    for f in &frames {
        let bodies = f.body_id.iter().filter(|&&b| b != 0).count();
        let valid = f.depth_mm.iter().filter(|&&d| d != 0).count();
        println!(
            "  {:5}: {:5.1} % pixels on bodies, {:5.1} % valid depth",
            f.camera,
            100.0 * bodies as f64 / f.body_id.len() as f64,
            100.0 * valid as f64 / f.depth_mm.len() as f64
        );
    }

    // GEOMVLA_RENDER_DUMP=<dir> writes each camera's colour and colormapped depth as PPM.
    if let Ok(dir) = std::env::var("GEOMVLA_RENDER_DUMP") {
        for f in &frames {
            let depth = depth_colormap(&f.depth_mm, 100, 1500);
            for (suffix, rgb) in [("color", &f.color), ("depth", &depth)] {
                let path = std::path::Path::new(&dir).join(format!("{}_{suffix}.ppm", f.camera));
                let mut bytes = format!("P6\n{} {}\n255\n", f.width, f.height).into_bytes();
                bytes.extend_from_slice(rgb);
                std::fs::write(&path, bytes).expect("cannot write the dump");
            }
        }
    }

    let iterations = 200;
    // Per frame: wall time and, where the OS reports it, this thread's on-CPU time (ms).
    let mut wall: Vec<Vec<f64>> = vec![Vec::new(); cameras.len()];
    let mut cpu: Vec<Vec<f64>> = vec![Vec::new(); cameras.len()];
    let start = Instant::now();
    for it in 0..iterations {
        for (c, (name, k, t)) in cameras.iter().enumerate() {
            let cpu0 = on_cpu_ns();
            let t0 = Instant::now();
            raster
                .render_into(&items, k, t, name, it as u64, &mut frames[c])
                .unwrap();
            wall[c].push(t0.elapsed().as_secs_f64() * 1e3);
            if let Some((a, b)) = cpu0.zip(on_cpu_ns()) {
                cpu[c].push((b - a) as f64 * 1e-6);
            }
        }
    }
    let total = start.elapsed().as_secs_f64();
    let stats = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let p99 = v[((v.len() as f64 * 0.99).ceil() as usize).clamp(1, v.len()) - 1];
        (mean, p99)
    };
    println!("per camera frame ({iterations} frames each, single thread):");
    for (c, cam) in cameras.iter().enumerate() {
        let (mean, p99) = stats(&wall[c]);
        let cpu_text = if cpu[c].is_empty() {
            "on-CPU n/a".to_string()
        } else {
            let (m, p) = stats(&cpu[c]);
            format!("on-CPU mean {m:6.3} ms  p99 {p:6.3} ms")
        };
        println!(
            "  {:5}: wall mean {mean:6.3} ms  p99 {p99:6.3} ms | {cpu_text}",
            cam.0
        );
    }
    let all_wall: Vec<f64> = wall.concat();
    let all_cpu: Vec<f64> = cpu.concat();
    let (mean, p99) = stats(&all_wall);
    println!(
        "all cameras: wall mean {mean:.3} ms  p99 {p99:.3} ms, {:.1} frames/s wall",
        all_wall.len() as f64 / total
    );
    if !all_cpu.is_empty() {
        let (m, p) = stats(&all_cpu);
        println!(
            "all cameras: on-CPU mean {m:.3} ms  p99 {p:.3} ms, {:.0} frames/s of one core \
             (3 cameras at 30 Hz need 90 frames/s)",
            1e3 / m
        );
    }
}
