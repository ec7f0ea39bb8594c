//! Rig config loading and its errors, ticks ↔ radians, and the ALOHA gripper mapping.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::f64::consts::{FRAC_PI_2, PI};

use geomvla_recorder::devices::dynamixel::units::RAD_PER_TICK;
use geomvla_recorder::devices::dynamixel::{
    FailurePolicy, JointCalibration, JointMode, RigConfig, RigError, Role,
};
use geomvla_recorder::station::arm::JOINT_NAMES;
use geomvla_recorder::station::gripper::{GripperMapping, GripperRange};

const RIG_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/rig/aloha2_right.toml"
);

fn rig_text() -> String {
    std::fs::read_to_string(RIG_PATH).unwrap()
}

#[test]
fn aloha2_rig_file_loads_with_the_aloha2_layout() {
    let rig = RigConfig::load(RIG_PATH).unwrap();
    assert_eq!(rig.name, "aloha2_right");
    assert_eq!(rig.gripper, GripperMapping::ALOHA2);
    for (arm, role) in [(&rig.leader, Role::Leader), (&rig.follower, Role::Follower)] {
        assert_eq!(arm.role, role);
        assert_eq!(arm.baud, 1_000_000);
        assert_eq!(arm.servo_ids(), vec![1, 2, 3, 4, 5, 6, 7, 8, 9]);
        let names: Vec<&str> = arm.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, JOINT_NAMES);
        assert_eq!(arm.joints[1].shadow_id, Some(3));
        assert_eq!(arm.joints[2].shadow_id, Some(5));
        assert!(arm.joints[1].shadow_reverse && arm.joints[2].shadow_reverse);
    }
    assert_eq!(rig.follower.port, "/dev/ttyDXL_follower_right");
    assert_eq!(rig.follower.failure_policy, FailurePolicy::Hold);
    let gripper = &rig.follower.joints[6];
    assert_eq!(gripper.mode, JointMode::CurrentBasedPosition);
    assert_eq!(gripper.current_limit, Some(300));
    assert_eq!(rig.leader.joints[6].mode, JointMode::Position);
    let limits = rig.follower.limits();
    assert_eq!(limits.upper[2], 1.6057);
    assert_eq!(limits.lower[1], -1.85);
    // The ALOHA start pose is inside the follower's limits.
    for (i, q) in geomvla_recorder::station::arm::START_POSE
        .iter()
        .enumerate()
    {
        assert!(
            limits.lower[i] <= *q && *q <= limits.upper[i],
            "{}",
            JOINT_NAMES[i]
        );
    }
}

fn error_of(text: &str) -> String {
    RigConfig::from_toml_str(text, "my_rig.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn parse_errors_name_the_file_and_the_field() {
    let text = rig_text().replacen("timeout_ms = 10\n", "", 1);
    let e = error_of(&text);
    assert!(
        e.starts_with("my_rig.toml: ") && e.contains("timeout_ms"),
        "{e}"
    );

    let text = rig_text().replacen("retries = 3", "retrys = 3", 1);
    let e = error_of(&text);
    assert!(e.contains("my_rig.toml") && e.contains("retrys"), "{e}");

    let text = rig_text().replacen(
        "failure_policy = \"hold\"",
        "failure_policy = \"freeze\"",
        1,
    );
    let e = error_of(&text);
    assert!(e.contains("freeze") && e.contains("torque_off"), "{e}");

    let text = rig_text().replacen("id = 1\n", "id = \"one\"\n", 1);
    assert!(error_of(&text).contains("id"));

    match RigConfig::load("/nonexistent/rig.toml") {
        Err(RigError::Io { origin, .. }) => assert_eq!(origin, "/nonexistent/rig.toml"),
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

#[test]
fn invalid_values_name_the_field_path() {
    let cases = [
        // Elbow's id collides with the shoulder shadow (leader arm comes first).
        (
            "id = 4\nshadow_id = 5",
            "id = 3\nshadow_id = 5",
            "leader.joints[2].id",
            "already used by shoulder.shadow_id",
        ),
        (
            "name = \"forearm_roll\"",
            "name = \"wrist\"",
            "leader.joints[3].name",
            "expected \"forearm_roll\"",
        ),
        (
            "direction = 1\nlower = -3.14",
            "direction = 2\nlower = -3.14",
            "leader.joints[0].direction",
            "1 or -1",
        ),
        (
            "lower = -1.7628",
            "lower = 1.7",
            "follower.joints[2].lower",
            "lower < upper",
        ),
        (
            "offset = 0.0\ndirection = 1\nlower = -3.14",
            "offset = 1.0\ndirection = 1\nlower = -3.14",
            "leader.joints[0].lower",
            "single-turn range",
        ),
        (
            "current_limit = 300",
            "current_limit = 5000",
            "follower.joints[6].current_limit",
            "2047",
        ),
        (
            "role = \"follower\"",
            "role = \"leader\"",
            "follower.role",
            "must have role",
        ),
        (
            "timeout_ms = 10\n\n[[follower",
            "timeout_ms = 0\n\n[[follower",
            "follower.timeout_ms",
            "1..=1000",
        ),
        (
            "open = 1.6214",
            "open = 0.6197",
            "gripper.follower",
            "different",
        ),
        (
            "max_step = 0.1",
            "max_step = -0.1",
            "leader.joints[0].max_step",
            "positive",
        ),
    ];
    for (from, to, field, words) in cases {
        let text = rig_text();
        assert!(
            text.contains(from),
            "test case pattern {from:?} not in the rig file"
        );
        let text = text.replacen(from, to, 1);
        match RigConfig::from_toml_str(&text, "my_rig.toml") {
            Err(e @ RigError::Invalid { .. }) => {
                let msg = e.to_string();
                assert!(msg.starts_with(&format!("my_rig.toml: {field}: ")), "{msg}");
                assert!(msg.contains(words), "{msg}");
            }
            other => panic!("{to:?}: expected an invalid-value error, got {other:?}"),
        }
    }
    // Dropping a joint.
    let text = rig_text();
    let start = text.find("[[follower.joints]]").unwrap();
    let cut = text[start..].find("\n[[follower.joints]]").unwrap() + start + 1;
    let text = format!("{}{}", &text[..start], &text[cut..]);
    let e = error_of(&text);
    assert!(
        e.contains("follower.joints: 6 joints given, expected 7"),
        "{e}"
    );
}

#[test]
fn ticks_radians_round_trips_with_offsets_and_direction() {
    let cals = [
        JointCalibration::default(),
        JointCalibration {
            offset: 0.3,
            direction: 1.0,
        },
        JointCalibration {
            offset: -1.2,
            direction: -1.0,
        },
        JointCalibration {
            offset: PI / 2.0,
            direction: -1.0,
        },
    ];
    for cal in cals {
        for ticks in 0..4096 {
            assert_eq!(cal.radians_to_ticks(cal.ticks_to_radians(ticks)), ticks);
        }
        for k in 0..1000 {
            let q = -3.0 + 6.0 * f64::from(k) / 1000.0;
            let back = cal.ticks_to_radians(cal.radians_to_ticks(q));
            assert!(
                (back - q).abs() <= RAD_PER_TICK / 2.0 + 1e-12,
                "{q} -> {back}"
            );
        }
    }
    let plain = JointCalibration::default();
    assert_eq!(plain.ticks_to_radians(2048), 0.0);
    assert!((plain.ticks_to_radians(3072) - FRAC_PI_2).abs() < 1e-12);
    assert!((plain.ticks_to_radians(0) + PI).abs() < 1e-12);
    let mirrored = JointCalibration {
        offset: 0.25,
        direction: -1.0,
    };
    assert_eq!(mirrored.ticks_to_radians(2048), 0.25);
    assert!((mirrored.ticks_to_radians(3072) - (0.25 - FRAC_PI_2)).abs() < 1e-12);
    assert_eq!(mirrored.radians_to_ticks(0.25 - FRAC_PI_2), 3072);
    // Velocity 1 unit = 0.229 rev/min; current 1 unit = 2.69 mA; both follow direction.
    assert!((plain.velocity_to_rad_s(100) - 100.0 * 0.229 * 2.0 * PI / 60.0).abs() < 1e-12);
    assert!((mirrored.current_to_amps(100) + 0.269).abs() < 1e-12);
}

#[test]
fn gripper_mapping_reproduces_the_aloha2_ends() {
    let m = GripperMapping::ALOHA2;
    assert!((m.leader_to_follower(0.8298) - 1.6214).abs() < 1e-12);
    assert!((m.leader_to_follower(-0.0552) - 0.6197).abs() < 1e-12);
    let mid_leader = (0.8298 + -0.0552) / 2.0;
    assert!((m.leader_to_follower(mid_leader) - (1.6214 + 0.6197) / 2.0).abs() < 1e-12);
    let f = GripperRange::ALOHA2_FOLLOWER;
    assert!((f.normalize(1.6214) - 1.0).abs() < 1e-12);
    assert!(f.normalize(0.6197).abs() < 1e-12);
    assert!((f.unnormalize(f.normalize(1.1)) - 1.1).abs() < 1e-12);
    assert!((m.follower_normalized(1.6214) - 1.0).abs() < 1e-12);
}
