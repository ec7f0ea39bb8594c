//! Geometric checks of the CPU rasteriser against analytic ray casting: depth, body ids,
//! occlusion, coverage without cracks, near-plane clipping, depth range, determinism.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::raster::{Mesh, Rasterizer, RenderItem, RenderSettings};
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_recorder::station::pinhole::CameraIntrinsics;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn intrinsics() -> CameraIntrinsics {
    CameraIntrinsics {
        fx: 450.0,
        fy: 450.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
        depth_min: 0.05,
        depth_max: 4.0,
    }
}

/// Optical camera pose at `eye` looking at `target` (x right, y down, z forward), `up` ≈ -y.
fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

fn ray_cam(k: &CameraIntrinsics, u: u32, v: u32) -> Vector3<f64> {
    Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0)
}

/// Camera-frame depth where the ray of pixel (u, v) enters the box, if it does (slab test).
fn ray_box_depth(
    k: &CameraIntrinsics,
    t_base_cam: &Isometry3<f64>,
    t_base_box: &Isometry3<f64>,
    half: &Vector3<f64>,
    u: u32,
    v: u32,
) -> Option<f64> {
    let t_box_cam = t_base_box.inverse() * t_base_cam;
    let o = t_box_cam.translation.vector;
    let d = t_box_cam.rotation * ray_cam(k, u, v);
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for i in 0..3 {
        if d[i].abs() < 1e-15 {
            if o[i].abs() > half[i] {
                return None;
            }
            continue;
        }
        let (a, b) = ((-half[i] - o[i]) / d[i], (half[i] - o[i]) / d[i]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

fn pixel(frame: &RgbdFrame, u: u32, v: u32) -> usize {
    (v * frame.width + u) as usize
}

#[test]
fn box_depth_matches_ray_cast_and_unprojects_onto_the_box() {
    let k = intrinsics();
    let half = Vector3::new(0.2, 0.15, 0.1);
    let mesh = Mesh::cuboid(half).unwrap();
    let t_base_box = Isometry3::new(Vector3::new(0.1, -0.05, 0.1), Vector3::new(0.0, 0.0, 0.5));
    let item = RenderItem {
        mesh: &mesh,
        t_base_body: t_base_box,
        color: [200, 100, 50],
        body_id: 7,
    };
    let target = Point3::new(0.1, -0.05, 0.1);
    let poses = [
        // Frontal-ish from above, oblique from the side, grazing low, steep from above.
        look_at(Point3::new(0.05, -0.9, 0.5), target, Vector3::z()),
        look_at(Point3::new(0.9, 0.6, 0.35), target, Vector3::z()),
        look_at(Point3::new(-0.8, -0.4, 0.12), target, Vector3::z()),
        look_at(Point3::new(0.2, 0.0, 1.2), target, Vector3::y()),
    ];
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    for (pose_index, t_base_cam) in poses.iter().enumerate() {
        let frame = raster.render(&[item], &k, t_base_cam, "front", 1).unwrap();
        let (mut checked, mut coverage_mismatch) = (0, 0);
        for v in 0..k.height {
            for u in 0..k.width {
                let i = pixel(&frame, u, v);
                let expected = ray_box_depth(&k, t_base_cam, &t_base_box, &half, u, v);
                let covered = frame.body_id[i] == 7;
                if covered != expected.is_some() {
                    coverage_mismatch += 1;
                    continue;
                }
                let Some(z) = expected else {
                    assert_eq!(frame.body_id[i], 0);
                    assert_eq!(frame.depth_mm[i], 0);
                    assert_eq!(&frame.color[3 * i..3 * i + 3], &[32, 32, 40]);
                    continue;
                };
                let d = frame.depth_m(u, v).expect("box pixel without depth");
                assert!(
                    (d - z).abs() <= 0.0005 + 1e-6,
                    "pose {pose_index} pixel ({u},{v}): depth {d} vs ray cast {z}"
                );
                // Unprojected through K and T_base_cam, the pixel lies on the box surface.
                let p_box =
                    t_base_box.inverse() * (t_base_cam * k.unproject(u as f64, v as f64, d));
                let surface = (0..3)
                    .map(|a| p_box[a].abs() - half[a])
                    .fold(f64::NEG_INFINITY, f64::max);
                assert!(
                    surface.abs() < 0.002,
                    "pose {pose_index} pixel ({u},{v}) is {surface} m off the box"
                );
                checked += 1;
            }
        }
        assert!(
            checked > 2000,
            "pose {pose_index}: only {checked} box pixels"
        );
        // Only pixel centres within the 1/256 px vertex snapping of a silhouette may differ.
        assert!(
            coverage_mismatch <= 8,
            "pose {pose_index}: {coverage_mismatch} pixels differ from ray casting"
        );
    }
}

#[test]
fn nearer_box_occludes_farther_whatever_the_draw_order() {
    let k = intrinsics();
    let near_box = Mesh::cuboid(Vector3::new(0.05, 0.05, 0.05)).unwrap();
    let far_box = Mesh::cuboid(Vector3::new(0.2, 0.2, 0.05)).unwrap();
    let t_base_cam = Isometry3::identity();
    let near = RenderItem {
        mesh: &near_box,
        t_base_body: Isometry3::translation(0.02, 0.0, 0.6),
        color: [255, 0, 0],
        body_id: 1,
    };
    let far = RenderItem {
        mesh: &far_box,
        t_base_body: Isometry3::translation(0.0, 0.0, 1.0),
        color: [0, 255, 0],
        body_id: 2,
    };
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    let a = raster
        .render(&[near, far], &k, &t_base_cam, "c", 0)
        .unwrap();
    let b = raster
        .render(&[far, near], &k, &t_base_cam, "c", 0)
        .unwrap();
    assert_eq!(a, b, "draw order changed the image");
    // Image centre ray passes through both boxes: the near one is seen, at its front face.
    let c = pixel(&a, 320, 240);
    assert_eq!(a.body_id[c], 1);
    assert_eq!(a.depth_mm[c], 550);
    // Left of the near box only the far one is seen.
    let l = pixel(&a, 260, 240);
    assert_eq!(a.body_id[l], 2);
    assert_eq!(a.depth_mm[l], 950);
    // Both are visible, with roughly the expected areas (front faces only).
    let count = |id| a.body_id.iter().filter(|&&b| b == id).count();
    let near_area = (0.1 * 450.0 / 0.55f64).powi(2);
    assert!((count(1) as f64 - near_area).abs() < 0.03 * near_area);
    assert!(count(2) > 10_000);
}

#[test]
fn quad_of_two_triangles_covering_the_image_has_no_gaps() {
    let k = intrinsics();
    // A plane far larger than the view (guard-band clipped), split along a diagonal.
    let quad = Mesh::new(
        vec![
            Point3::new(-20.0, -20.0, 0.0),
            Point3::new(20.0, -20.0, 0.0),
            Point3::new(20.0, 20.0, 0.0),
            Point3::new(-20.0, 20.0, 0.0),
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap();
    let item = RenderItem {
        mesh: &quad,
        t_base_body: Isometry3::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 0.3)),
        color: [128, 128, 128],
        body_id: 3,
    };
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    for (eye, up) in [
        (Point3::new(0.0, 0.0, 1.0), Vector3::y()),
        (Point3::new(0.3, -0.7, 0.6), Vector3::z()),
        (Point3::new(-0.2, 0.4, 0.8), Vector3::z()),
    ] {
        let t_base_cam = look_at(eye, Point3::new(0.05, 0.02, 0.0), up);
        let frame = raster.render(&[item], &k, &t_base_cam, "c", 0).unwrap();
        let holes = frame.body_id.iter().filter(|&&b| b != 3).count();
        assert_eq!(holes, 0, "eye {eye:?}: {holes} uncovered pixels");
    }
}

#[test]
fn cylinder_and_cup_silhouettes_have_no_holes() {
    let k = intrinsics();
    let cylinder = Mesh::cylinder(0.05, 0.1, 32).unwrap();
    let cup = Mesh::cup(0.04, 0.1, 0.005, 32).unwrap();
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    for (mesh, id) in [(&cylinder, 4u16), (&cup, 5u16)] {
        for eye in [Point3::new(0.5, -0.4, 0.45), Point3::new(-0.2, 0.35, 0.2)] {
            let item = RenderItem {
                mesh,
                t_base_body: Isometry3::identity(),
                color: [90, 140, 220],
                body_id: id,
            };
            let t_base_cam = look_at(eye, Point3::new(0.0, 0.0, 0.03), Vector3::z());
            let frame = raster.render(&[item], &k, &t_base_cam, "c", 0).unwrap();
            // Both shapes are convex in outline: every row and column of the silhouette is
            // one unbroken run of pixels.
            let runs = |cells: &mut dyn Iterator<Item = bool>| {
                let mut runs = 0;
                let mut prev = false;
                for c in cells {
                    if c && !prev {
                        runs += 1;
                    }
                    prev = c;
                }
                runs
            };
            let mut total = 0;
            for v in 0..k.height {
                let row = &mut (0..k.width).map(|u| frame.body_id[pixel(&frame, u, v)] == id);
                assert!(
                    runs(row) <= 1,
                    "eye {eye:?}: row {v} of body {id} has a gap"
                );
                total += (0..k.width)
                    .filter(|&u| frame.body_id[pixel(&frame, u, v)] == id)
                    .count();
            }
            for u in 0..k.width {
                let col = &mut (0..k.height).map(|v| frame.body_id[pixel(&frame, u, v)] == id);
                assert!(
                    runs(col) <= 1,
                    "eye {eye:?}: column {u} of body {id} has a gap"
                );
            }
            assert!(total > 3000, "body {id} only covers {total} pixels");
        }
    }
}

#[test]
fn box_straddling_the_near_plane_keeps_its_visible_part() {
    let mut k = intrinsics();
    k.depth_min = 0.0;
    // A box beside the camera from behind it (z = -0.2) to z = 0.5: only its face x = 0.05,
    // which crosses the near plane, faces the camera.
    let half = Vector3::new(0.125, 0.1, 0.35);
    let t_base_box = Isometry3::translation(0.175, 0.0, 0.15);
    let mesh = Mesh::cuboid(half).unwrap();
    let item = RenderItem {
        mesh: &mesh,
        t_base_body: t_base_box,
        color: [255, 255, 255],
        body_id: 9,
    };
    let t_base_cam = Isometry3::identity();
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    let frame = raster.render(&[item], &k, &t_base_cam, "wrist", 0).unwrap();
    let (mut covered, mut mismatch) = (0, 0);
    for v in 0..k.height {
        for u in 0..k.width {
            let i = pixel(&frame, u, v);
            let d = ray_cam(&k, u, v);
            // The ray meets the plane x = 0.05 at depth 0.05 / dx.
            let z = 0.05 / d.x;
            let expected = d.x > 0.0 && z <= 0.5 && (z * d.y).abs() <= 0.1;
            if expected != (frame.body_id[i] == 9) {
                mismatch += 1;
                continue;
            }
            if expected {
                covered += 1;
                let got = frame.depth_m(u, v).unwrap();
                assert!((got - z).abs() <= 0.0005 + 1e-6, "({u},{v}): {got} vs {z}");
            }
        }
    }
    assert!(
        covered > 5000,
        "only {covered} pixels of the face are drawn"
    );
    assert!(mismatch <= 8, "{mismatch} pixels differ from the ray cast");
    let z_min = frame.depth_mm.iter().filter(|&&d| d > 0).min().unwrap();
    assert!(*z_min < 80, "nearest drawn depth {z_min} mm");
    // Also check ray_box_depth agrees with the plane reasoning for one pixel.
    assert!(ray_box_depth(&k, &t_base_cam, &t_base_box, &half, 600, 240).is_some());
}

#[test]
fn depth_outside_the_sensor_range_is_invalid_but_still_drawn() {
    let mesh = Mesh::cuboid(Vector3::new(0.1, 0.1, 0.1)).unwrap();
    let item = RenderItem {
        mesh: &mesh,
        t_base_body: Isometry3::translation(0.0, 0.0, 1.1),
        color: [10, 200, 10],
        body_id: 2,
    };
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    let centre = pixel(
        &raster
            .render(&[], &intrinsics(), &Isometry3::identity(), "c", 0)
            .unwrap(),
        320,
        240,
    );
    for (depth_min, depth_max, expected) in [(0.2, 3.0, 1000), (0.2, 0.9, 0), (1.05, 3.0, 0)] {
        let mut k = intrinsics();
        k.depth_min = depth_min;
        k.depth_max = depth_max;
        let frame = raster
            .render(&[item], &k, &Isometry3::identity(), "c", 0)
            .unwrap();
        assert_eq!(
            frame.depth_mm[centre], expected,
            "range [{depth_min}, {depth_max}]"
        );
        assert_eq!(frame.body_id[centre], 2);
        assert_ne!(&frame.color[3 * centre..3 * centre + 3], &[32, 32, 40]);
    }
}

/// A mesh index, pose, colour and body id.
type Placement = (usize, Isometry3<f64>, [u8; 3], u16);

fn station_scene() -> (Vec<Mesh>, Vec<Placement>) {
    let meshes = vec![
        Mesh::cuboid(Vector3::new(0.5, 0.3, 0.02)).unwrap(),
        Mesh::cup(0.04, 0.1, 0.004, 32).unwrap(),
        Mesh::cylinder(0.03, 0.06, 32).unwrap(),
        Mesh::sphere(0.035, 24).unwrap(),
        Mesh::capsule(0.02, 0.08, 16).unwrap(),
    ];
    let placed = vec![
        (
            0,
            Isometry3::translation(0.0, 0.0, -0.02),
            [150, 110, 70],
            1,
        ),
        (1, Isometry3::translation(0.1, 0.05, 0.0), [220, 60, 60], 2),
        (
            2,
            Isometry3::translation(-0.15, 0.1, 0.06),
            [60, 200, 90],
            3,
        ),
        (
            3,
            Isometry3::translation(0.0, -0.12, 0.035),
            [240, 220, 50],
            4,
        ),
        (
            4,
            Isometry3::new(Vector3::new(-0.05, -0.05, 0.2), Vector3::new(0.8, 0.3, 0.0)),
            [120, 120, 130],
            5,
        ),
    ];
    (meshes, placed)
}

#[test]
fn rendering_is_deterministic_and_reused_buffers_do_not_leak() {
    let (meshes, placed) = station_scene();
    let items: Vec<RenderItem> = placed
        .iter()
        .map(|&(m, t, color, body_id)| RenderItem {
            mesh: &meshes[m],
            t_base_body: t,
            color,
            body_id,
        })
        .collect();
    let k = intrinsics();
    let wrist = look_at(
        Point3::new(0.05, 0.0, 0.17),
        Point3::new(0.08, 0.02, 0.0),
        Vector3::x(),
    );
    let front = look_at(Point3::new(0.0, -0.9, 0.6), Point3::origin(), Vector3::z());
    let mut a = Rasterizer::new(RenderSettings::default()).unwrap();
    let mut b = Rasterizer::new(RenderSettings::default()).unwrap();
    let first = a.render(&items, &k, &wrist, "wrist", 42).unwrap();
    // Another frame in between, then into a reused frame from a different camera.
    let mut reused = a.render(&items, &k, &front, "front", 7).unwrap();
    a.render_into(&items, &k, &wrist, "wrist", 42, &mut reused)
        .unwrap();
    let other = b.render(&items, &k, &wrist, "wrist", 42).unwrap();
    assert_eq!(first, reused);
    assert_eq!(first, other);
    assert_eq!((first.camera.as_str(), first.stamp_ns), ("wrist", 42));
    // Every body is in view of the front camera.
    let front_frame = b.render(&items, &k, &front, "front", 7).unwrap();
    for id in 1..=5u16 {
        assert!(front_frame.body_id.contains(&id), "body {id} not visible");
    }
}

#[test]
fn faces_are_lit_by_lambert_with_ambient() {
    let mesh = Mesh::cuboid(Vector3::new(0.1, 0.1, 0.1)).unwrap();
    let settings = RenderSettings {
        light_dir_base: Vector3::z(),
        ambient: 0.25,
        ..RenderSettings::default()
    };
    let item = RenderItem {
        mesh: &mesh,
        t_base_body: Isometry3::identity(),
        color: [200, 100, 40],
        body_id: 1,
    };
    // Looking down at the top face (lit) and, from the side, at a vertical face (ambient).
    let mut raster = Rasterizer::new(settings).unwrap();
    let k = intrinsics();
    let top = look_at(Point3::new(0.0, 0.0, 1.0), Point3::origin(), Vector3::y());
    let side = look_at(Point3::new(1.0, 0.0, 0.0), Point3::origin(), Vector3::z());
    let f = raster.render(&[item], &k, &top, "c", 0).unwrap();
    let c = 3 * pixel(&f, 320, 240);
    assert_eq!(&f.color[c..c + 3], &[200, 100, 40]);
    let f = raster.render(&[item], &k, &side, "c", 0).unwrap();
    assert_eq!(&f.color[c..c + 3], &[50, 25, 10]);
}

#[test]
fn open_surfaces_show_their_back_only_when_two_sided() {
    let quad = Mesh::new(
        vec![
            Point3::new(-0.1, -0.1, 0.0),
            Point3::new(0.1, -0.1, 0.0),
            Point3::new(0.1, 0.1, 0.0),
            Point3::new(-0.1, 0.1, 0.0),
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap();
    let k = intrinsics();
    // Normal +z; a camera below looking up sees the back.
    let below = look_at(Point3::new(0.0, 0.0, -0.5), Point3::origin(), Vector3::y());
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    let centre = 240 * 640 + 320;
    for (two_sided, expected) in [(false, 0u16), (true, 6u16)] {
        let mesh = quad.clone().with_two_sided(two_sided);
        let item = RenderItem {
            mesh: &mesh,
            t_base_body: Isometry3::identity(),
            color: [255, 255, 255],
            body_id: 6,
        };
        let f = raster.render(&[item], &k, &below, "c", 0).unwrap();
        assert_eq!(f.body_id[centre], expected, "two_sided = {two_sided}");
    }
}

#[test]
fn bad_cameras_are_rejected_with_a_reason() {
    let mut raster = Rasterizer::new(RenderSettings::default()).unwrap();
    let mut k = intrinsics();
    k.fx = 0.0;
    let err = raster
        .render(&[], &k, &Isometry3::identity(), "front", 0)
        .unwrap_err();
    assert!(err.to_string().contains("front") && err.to_string().contains("fx"));
    let mut k = intrinsics();
    k.depth_max = k.depth_min;
    assert!(
        raster
            .render(&[], &k, &Isometry3::identity(), "front", 0)
            .is_err()
    );
    let pose = Isometry3::translation(f64::NAN, 0.0, 0.0);
    assert!(
        raster
            .render(&[], &intrinsics(), &pose, "front", 0)
            .is_err()
    );
    let bad = RenderSettings {
        near_clip: 0.0,
        ..RenderSettings::default()
    };
    assert!(Rasterizer::new(bad).is_err());
}

#[test]
fn cup_is_open_at_the_top_and_solid_from_the_side() {
    let k = intrinsics();
    let cup = Mesh::cup(0.04, 0.1, 0.005, 32).unwrap();
    let item = RenderItem {
        mesh: &cup,
        t_base_body: Isometry3::identity(),
        color: [200, 200, 200],
        body_id: 3,
    };
    let mut raster = Rasterizer::default();
    let centre = 240 * 640 + 320;
    // From 0.3 m above the origin the centre ray goes through the opening to the floor.
    let above = look_at(Point3::new(0.0, 0.0, 0.3), Point3::origin(), Vector3::y());
    let f = raster.render(&[item], &k, &above, "wrist", 0).unwrap();
    assert_eq!((f.body_id[centre], f.depth_mm[centre]), (3, 295));
    // From the side at mid height it meets the outer wall at a vertex line (x = 0.04).
    let side = look_at(
        Point3::new(0.5, 0.0, 0.05),
        Point3::new(0.0, 0.0, 0.05),
        Vector3::z(),
    );
    let f = raster.render(&[item], &k, &side, "front", 0).unwrap();
    assert_eq!((f.body_id[centre], f.depth_mm[centre]), (3, 460));
}

#[test]
fn random_scenes_around_and_through_the_camera_render_without_panics() {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let k = CameraIntrinsics {
        fx: 110.0,
        fy: 110.0,
        cx: 79.5,
        cy: 59.5,
        width: 160,
        height: 120,
        depth_min: 0.05,
        depth_max: 4.0,
    };
    let meshes = [
        Mesh::cuboid(Vector3::new(0.05, 0.3, 0.02)).unwrap(),
        Mesh::cuboid(Vector3::new(40.0, 30.0, 0.5)).unwrap(),
        Mesh::cup(0.04, 0.1, 0.004, 16).unwrap(),
        Mesh::capsule(0.02, 0.3, 12).unwrap().with_two_sided(true),
    ];
    let mut raster = Rasterizer::default();
    for round in 0..150 {
        let items: Vec<RenderItem> = (0..6)
            .map(|i| {
                // Bodies from 1 mm to 30 m away in all directions, some around the camera.
                let scale = 10f64.powf(rng.random_range(-3.0..1.5));
                let t = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ) * scale;
                let r = Vector3::new(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                );
                RenderItem {
                    mesh: &meshes[rng.random_range(0..meshes.len())],
                    t_base_body: Isometry3::new(t, r),
                    color: [200, 100, 50],
                    body_id: i + 1,
                }
            })
            .collect();
        let f = raster
            .render(&items, &k, &Isometry3::identity(), "c", round)
            .unwrap();
        // Every drawn pixel names a body; depth is only where a body is.
        for (&id, &d) in f.body_id.iter().zip(&f.depth_mm) {
            assert!(id <= 6);
            assert!(
                d == 0 || (id != 0 && (50..=4000).contains(&d)),
                "id {id} depth {d}"
            );
        }
    }
}
