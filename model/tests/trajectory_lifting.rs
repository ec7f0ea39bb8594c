//! Lifting patch centres into the base frame, bilinear depth and observation validation.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_model::error::ModelError;
use geomvla_model::lifting::{
    bilinear_depth, lift_anchors, lift_grid, patch_centre_pixel, project, unproject,
};
use geomvla_model::observation::{ArmProprio, CameraView, Observation};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_view(rng: &mut ChaCha8Rng, width: u32, height: u32) -> CameraView {
    let axis = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    ) * rng.random_range(0.0..3.0);
    let t = Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.0..1.5),
        ),
        UnitQuaternion::from_scaled_axis(axis),
    );
    let pixels = (width * height) as usize;
    CameraView {
        name: "cam_high".into(),
        width,
        height,
        rgb: vec![128; 3 * pixels],
        depth_m: (0..pixels).map(|_| rng.random_range(0.3..2.0)).collect(),
        fx: rng.random_range(200.0..800.0),
        fy: rng.random_range(200.0..800.0),
        cx: width as f64 / 2.0 + rng.random_range(-20.0..20.0),
        cy: height as f64 / 2.0 + rng.random_range(-20.0..20.0),
        t_base_cam: t,
    }
}

#[test]
fn lifting_then_projecting_returns_the_patch_centre() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for trial in 0..20 {
        let view = random_view(&mut rng, 64 + trial, 48 + 2 * trial);
        let lifted = lift_grid(&view, 8).expect("valid view");
        assert_eq!(lifted.positions.len(), 64);
        for (i, p) in lifted.positions.iter().enumerate() {
            assert!(lifted.valid[i]);
            let (row, col) = (i / 8, i % 8);
            let px = patch_centre_pixel(view.width, view.height, 8, row, col);
            assert_eq!(lifted.pixels[i], px);
            let p = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let [u, v, depth] = project(&view, &p).expect("in front of the camera");
            assert!((u - px[0]).abs() < 1e-2, "trial {trial} u {u} vs {}", px[0]);
            assert!((v - px[1]).abs() < 1e-2, "trial {trial} v {v} vs {}", px[1]);
            let d = bilinear_depth(&view, px[0], px[1]).unwrap();
            assert!((depth - d).abs() < 1e-4);
            let uv = lifted.uv[i];
            assert!((uv[0] as f64 - (col as f64 + 0.5) / 8.0).abs() < 1e-6);
            assert!((uv[1] as f64 - (row as f64 + 0.5) / 8.0).abs() < 1e-6);
        }
        // Exact (f64) round trip through unproject/project at an arbitrary pixel.
        let p = unproject(&view, 10.25, 7.75, 1.234);
        let [u, v, d] = project(&view, &p).unwrap();
        assert!((u - 10.25).abs() < 1e-9 && (v - 7.75).abs() < 1e-9 && (d - 1.234).abs() < 1e-9);
    }
}

fn two_by_two(depths: [f32; 4]) -> CameraView {
    CameraView {
        name: "tiny".into(),
        width: 2,
        height: 2,
        rgb: vec![0; 12],
        depth_m: depths.to_vec(),
        fx: 100.0,
        fy: 100.0,
        cx: 0.5,
        cy: 0.5,
        t_base_cam: Isometry3::identity(),
    }
}

#[test]
fn bilinear_depth_uses_only_valid_neighbours() {
    let full = two_by_two([1.0, 2.0, 3.0, 4.0]);
    assert!((bilinear_depth(&full, 0.5, 0.5).unwrap() - 2.5).abs() < 1e-12);
    assert!((bilinear_depth(&full, 0.25, 0.0).unwrap() - 1.25).abs() < 1e-12);
    // Pixel (0, 1) invalid: the remaining weights are renormalised.
    let holed = two_by_two([1.0, 2.0, 0.0, 4.0]);
    assert!((bilinear_depth(&holed, 0.5, 0.5).unwrap() - 7.0 / 3.0).abs() < 1e-12);
    let expected = (0.375 * 1.0 + 0.125 * 2.0 + 0.125 * 4.0) / 0.625;
    assert!((bilinear_depth(&holed, 0.25, 0.5).unwrap() - expected).abs() < 1e-12);
    // NaN counts as invalid too; with only zero-weight valid neighbours their mean is used.
    let nan = two_by_two([f32::NAN, 2.0, 0.0, 4.0]);
    assert!((bilinear_depth(&nan, 0.0, 0.0).unwrap() - 3.0).abs() < 1e-12);
    assert_eq!(
        bilinear_depth(&two_by_two([0.0, f32::NAN, 0.0, -1.0]), 0.5, 0.5),
        None
    );
}

#[test]
fn invalid_patches_are_masked_and_kept_on_their_ray() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut view = random_view(&mut rng, 40, 40);
    // Constant depth 1.5 except an invalid top-left 10×10 block (patch (0, 0) of a 4×4 grid).
    for y in 0..40 {
        for x in 0..40 {
            view.depth_m[y * 40 + x] = if x < 10 && y < 10 { 0.0 } else { 1.5 };
        }
    }
    let lifted = lift_anchors(&view, 4).unwrap();
    assert!(!lifted.valid[0]);
    assert_eq!(lifted.valid.iter().filter(|v| !**v).count(), 1);
    let p = lifted.positions[0];
    let [u, v, d] = project(&view, &Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)).unwrap();
    assert!((u - 4.5).abs() < 1e-3 && (v - 4.5).abs() < 1e-3);
    assert!((d - 1.5).abs() < 1e-4, "median valid depth, got {d}");
    view.depth_m.iter_mut().for_each(|d| *d = f32::NAN);
    let err = lift_grid(&view, 4).unwrap_err().to_string();
    assert!(err.contains("no valid depth"), "{err}");
}

fn valid_observation() -> Observation {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    Observation {
        views: vec![random_view(&mut rng, 16, 12)],
        proprio: vec![ArmProprio {
            ee_pose_base: Isometry3::identity(),
            gripper_open: 0.5,
        }],
        instruction: "pick up the cup".into(),
        objects: Vec::new(),
    }
}

fn error_of(obs: &Observation) -> String {
    match obs.validate() {
        Err(e @ ModelError::InvalidObservation(_)) => e.to_string(),
        other => panic!("expected an invalid-observation error, got {other:?}"),
    }
}

#[test]
fn bad_observations_give_clear_errors() {
    let obs = valid_observation();
    obs.validate().expect("valid observation");

    let mut o = obs.clone();
    o.views[0].rgb.pop();
    let e = error_of(&o);
    assert!(
        e.contains("cam_high") && e.contains("rgb buffer has 575 bytes"),
        "{e}"
    );

    let mut o = obs.clone();
    o.views[0].depth_m.push(1.0);
    assert!(error_of(&o).contains("depth buffer has 193 values, expected 16·12 = 192"));

    let mut o = obs.clone();
    o.views[0].fx = f64::NAN;
    assert!(error_of(&o).contains("intrinsic fx = NaN is not finite"));

    let mut o = obs.clone();
    o.views[0].fy = -3.0;
    assert!(error_of(&o).contains("must be positive"));

    let mut o = obs.clone();
    o.views[0].t_base_cam.rotation =
        UnitQuaternion::new_unchecked(Quaternion::new(2.0, 0.0, 0.0, 0.0));
    assert!(error_of(&o).contains("norm 2"));

    let mut o = obs.clone();
    o.views[0].t_base_cam.translation.vector.x = f64::INFINITY;
    assert!(error_of(&o).contains("non-finite"));

    let mut o = obs.clone();
    o.views.clear();
    assert!(error_of(&o).contains("no camera views"));
    assert!(o.front().is_err());

    let mut o = obs.clone();
    o.proprio[0].gripper_open = 1.5;
    assert!(error_of(&o).contains("arm 0: gripper_open = 1.5 is outside [0, 1]"));

    let mut o = obs;
    o.proprio.clear();
    assert!(error_of(&o).contains("no arm proprioception"));
}
