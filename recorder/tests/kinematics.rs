//! Forward kinematics against hand-computed values and IK round trips, for both ALOHA2 arms.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_assets::{VX300S_URDF, WX250S_URDF};
use geomvla_recorder::station::arm::START_POSE;
use geomvla_recorder::station::kinematics::{ArmModel, IkOptions};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Offsets of the arm from the published kinematics, as the test computes them by hand.
struct Dims {
    base_z: f64,
    shoulder_z: f64,
    elbow_x: f64,
    elbow_z: f64,
    /// forearm_roll + wrist_angle offsets along x.
    forearm_x: f64,
    /// wrist_rotate → ee_arm → fingers → ee_gripper offsets along x.
    hand_x: f64,
}

const VX300S: Dims = Dims {
    base_z: 0.079,
    shoulder_z: 0.04805,
    elbow_x: 0.05955,
    elbow_z: 0.3,
    forearm_x: 0.2 + 0.1,
    hand_x: 0.069744 + 0.042825 + 0.023 + 0.027575,
};
const WX250S: Dims = Dims {
    base_z: 0.072,
    shoulder_z: 0.03865,
    elbow_x: 0.04975,
    elbow_z: 0.25,
    forearm_x: 0.175 + 0.075,
    hand_x: 0.065 + 0.043 + 0.023 + 0.027575,
};

/// Planar FK by hand for waist = forearm_roll = wrist_rotate = 0: each pitch joint rotates about
/// +y, so a vector (x, 0, z) becomes (x cos θ + z sin θ, 0, −x sin θ + z cos θ).
fn hand_fk(d: &Dims, shoulder: f64, elbow: f64, wrist: f64) -> (Vector3<f64>, f64) {
    let rot = |x: f64, z: f64, t: f64| (x * t.cos() + z * t.sin(), -x * t.sin() + z * t.cos());
    let (t1, t2, t3) = (shoulder, shoulder + elbow, shoulder + elbow + wrist);
    let (ux, uz) = rot(d.elbow_x, d.elbow_z, t1);
    let (fx, fz) = rot(d.forearm_x, 0.0, t2);
    let (hx, hz) = rot(d.hand_x, 0.0, t3);
    (
        Vector3::new(ux + fx + hx, 0.0, d.base_z + d.shoulder_z + uz + fz + hz),
        t3,
    )
}

fn check_fk(urdf: &str, d: &Dims) {
    let arm = ArmModel::from_urdf_str(urdf, "test.urdf").unwrap();
    for q in [[0.0; 6], START_POSE] {
        let ee = arm.ee_pose(&q);
        let (p, pitch) = hand_fk(d, q[1], q[2], q[4]);
        assert!(
            (ee.translation.vector - p).norm() < 1e-9,
            "{q:?}: {} vs {p}",
            ee.translation.vector
        );
        let expected = nalgebra::UnitQuaternion::from_euler_angles(0.0, pitch, 0.0);
        assert!(ee.rotation.angle_to(&expected) < 1e-9);
        // link_poses agrees with ee_pose for the tool link.
        let poses = arm.link_poses(&q, 0.01);
        assert!((poses[arm.ee_link].translation.vector - p).norm() < 1e-9);
    }
    // At zero the vx300s tool is 0.522694 m forward and 0.42705 m up (sum of offsets).
    let zero = arm.ee_pose(&[0.0; 6]).translation.vector;
    assert!((zero.x - (d.elbow_x + d.forearm_x + d.hand_x)).abs() < 1e-12);
}

#[test]
fn fk_matches_hand_computation_for_follower_and_leader() {
    check_fk(VX300S_URDF, &VX300S);
    check_fk(WX250S_URDF, &WX250S);
    let vx = ArmModel::from_urdf_str(VX300S_URDF, "vx300s.urdf").unwrap();
    let zero = vx.ee_pose(&[0.0; 6]).translation.vector;
    assert!((zero - Vector3::new(0.522694, 0.0, 0.42705)).norm() < 1e-9);
}

#[test]
fn waist_rotates_the_tool_about_z() {
    let vx = ArmModel::from_urdf_str(VX300S_URDF, "vx300s.urdf").unwrap();
    let q = [std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0];
    let p = vx.ee_pose(&q).translation.vector;
    assert!((p - Vector3::new(0.0, 0.522694, 0.42705)).norm() < 1e-9);
}

#[test]
fn fingers_open_symmetrically() {
    let vx = ArmModel::from_urdf_str(VX300S_URDF, "vx300s.urdf").unwrap();
    let poses = vx.link_poses(&[0.0; 6], 0.02);
    let l = poses[vx.link_index("left_finger_link").unwrap()]
        .translation
        .vector;
    let r = poses[vx.link_index("right_finger_link").unwrap()]
        .translation
        .vector;
    assert!((l.y - 0.02).abs() < 1e-12 && (r.y + 0.02).abs() < 1e-12);
    assert_eq!(vx.finger_limits(), (0.0, 0.037));
}

#[test]
fn jacobian_matches_finite_differences() {
    let vx = ArmModel::from_urdf_str(VX300S_URDF, "vx300s.urdf").unwrap();
    let q = [0.3, -0.5, 0.7, 0.2, -0.4, 0.6];
    let jac = vx.jacobian(&q);
    let h = 1e-6;
    for k in 0..6 {
        let mut qp = q;
        qp[k] += h;
        let a = vx.ee_pose(&q);
        let b = vx.ee_pose(&qp);
        let dv = (b.translation.vector - a.translation.vector) / h;
        let dw = (b.rotation * a.rotation.inverse()).scaled_axis() / h;
        for r in 0..3 {
            assert!((jac[(r, k)] - dv[r]).abs() < 1e-5, "v {k} {r}");
            assert!((jac[(r + 3, k)] - dw[r]).abs() < 1e-5, "w {k} {r}");
        }
    }
}

fn ik_round_trips(urdf: &str) {
    let arm = ArmModel::from_urdf_str(urdf, "arm.urdf").unwrap();
    let (lo, hi) = arm.arm_limits();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let opts = IkOptions::default();
    let mut n = 0;
    while n < 100 {
        let q: [f64; 6] = std::array::from_fn(|i| {
            // Stay 0.1 rad inside the limits and within ±2.5 rad for the unlimited rolls.
            rng.random_range(lo[i].max(-2.5) + 0.1..hi[i].min(2.5) - 0.1)
        });
        let target: Isometry3<f64> = arm.ee_pose(&q);
        if target.translation.z < 0.02 {
            continue; // below the table: not a reachable pose of the station
        }
        n += 1;
        let sol = arm
            .solve_ik(&target, &START_POSE, &opts)
            .unwrap_or_else(|e| panic!("pose {n} from {q:?}: {e}"));
        for i in 0..6 {
            assert!(
                sol[i] >= lo[i] - 1e-12 && sol[i] <= hi[i] + 1e-12,
                "limit {i}"
            );
        }
        let got = arm.ee_pose(&sol);
        let dp = (got.translation.vector - target.translation.vector).norm();
        let dr = got.rotation.angle_to(&target.rotation);
        assert!(
            dp < 1e-3 && dr < 0.5f64.to_radians(),
            "pose {n}: {dp} m {dr} rad"
        );
    }
}

#[test]
fn ik_round_trips_fk_for_follower() {
    ik_round_trips(VX300S_URDF);
}

#[test]
fn ik_round_trips_fk_for_leader() {
    ik_round_trips(WX250S_URDF);
}

#[test]
fn unreachable_pose_is_an_error_not_a_panic() {
    let vx = ArmModel::from_urdf_str(VX300S_URDF, "vx300s.urdf").unwrap();
    let far = Isometry3::translation(2.0, 0.0, 0.3);
    let err = vx
        .solve_ik(&far, &START_POSE, &IkOptions::default())
        .unwrap_err();
    assert!(err.position_error_m > 1.0);
}

#[test]
fn malformed_urdf_names_the_file() {
    let err = ArmModel::from_urdf_str("<robot name=\"x\"><link", "broken.urdf").unwrap_err();
    assert!(err.to_string().starts_with("broken.urdf:"), "{err}");
    let no_arm = r#"<robot name="x"><link name="a"/><link name="b"/>
        <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
    let err = ArmModel::from_urdf_str(no_arm, "tiny.urdf")
        .unwrap_err()
        .to_string();
    assert!(err.contains("tiny.urdf") && err.contains("waist"), "{err}");
}
