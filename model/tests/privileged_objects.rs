//! The privileged-state diagnostic (`GeomVlaConfig::privileged_objects`): the action
//! denoiser reads one token per task object at its pose, and nothing else changes.

// A failed unwrap is this test failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use candle_core::Device;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::policy::{ActionTarget, GeomVla, Prediction, parameter_counts};
use nalgebra::{Isometry3, Vector3};
use policy_common::tiny_observation;

fn model(cfg: &GeomVlaConfig) -> GeomVla {
    random_weights(cfg, 3, &Device::Cpu).unwrap().0
}

fn block(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::new(Vector3::new(x, y, 0.02), Vector3::z() * yaw)
}

fn chunk_gap(a: &Prediction, b: &Prediction) -> f64 {
    a.actions
        .iter()
        .flatten()
        .zip(b.actions.iter().flatten())
        .map(|(x, y)| {
            (x.ee_pose_base.translation.vector - y.ee_pose_base.translation.vector).norm()
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_chunk_follows_the_objects_only_when_the_model_reads_them() {
    let mut obs = tiny_observation();
    obs.objects = vec![block(0.35, 0.0, 0.1), block(0.4, 0.1, -0.2)];
    let mut moved = obs.clone();
    moved.objects[0] = block(0.30, -0.08, 0.5);

    let plain = model(&GeomVlaConfig::preset("tiny").unwrap());
    assert_eq!(
        plain.step(&obs, 5).unwrap().actions,
        plain.step(&moved, 5).unwrap().actions,
        "a model without object slots must ignore the objects"
    );

    let cfg = GeomVlaConfig::preset("tiny")
        .unwrap()
        .with_privileged_objects(2);
    let privileged = model(&cfg);
    let a = privileged.step(&obs, 5).unwrap();
    assert_eq!(a.actions, privileged.step(&obs, 5).unwrap().actions);
    let gap = chunk_gap(&a, &privileged.step(&moved, 5).unwrap());
    assert!(gap > 1e-4, "moving a block moved the chunk by only {gap} m");
    // The object tokens are extra attention inputs, not scene tokens: nothing drawn changes.
    assert_eq!(
        a.scene_tokens,
        privileged.step(&moved, 5).unwrap().scene_tokens
    );

    let counts = parameter_counts(&cfg).unwrap();
    let objects = counts.iter().find(|(m, _)| m == "objects").unwrap().1;
    let d = cfg.florence2.hidden_size();
    assert_eq!(
        objects,
        (2 + 2) * d + d,
        "one linear map of slot one-hot and heading"
    );
}

#[test]
fn an_empty_slot_is_masked_and_no_objects_is_a_clear_error() {
    let cfg = GeomVlaConfig::preset("tiny")
        .unwrap()
        .with_privileged_objects(3);
    let m = model(&cfg);
    let mut obs = tiny_observation();
    let e = m.step(&obs, 1).unwrap_err().to_string();
    assert!(
        e.contains("task objects' poses") && e.contains("3 privileged object slot"),
        "{e}"
    );
    // Two objects in three slots leave the third masked; a third object is read.
    obs.objects = vec![block(0.35, 0.0, 0.1), block(0.4, 0.1, -0.2)];
    let two = m.step(&obs, 1).unwrap();
    let mut three = obs.clone();
    three.objects.push(block(0.2, 0.2, 0.0));
    assert!(chunk_gap(&two, &m.step(&three, 1).unwrap()) > 1e-4);

    let mut bad = obs.clone();
    bad.objects[1].translation.vector.x = f64::NAN;
    let e = m.step(&bad, 1).unwrap_err().to_string();
    assert!(
        e.contains("task object 1") && e.contains("non-finite"),
        "{e}"
    );
}

#[test]
fn the_action_loss_trains_the_object_tokens() {
    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};

    let cfg = GeomVlaConfig::preset("tiny")
        .unwrap()
        .with_privileged_objects(2);
    let varmap = VarMap::new();
    let m = GeomVla::new(
        &cfg,
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let mut obs = tiny_observation();
    obs.objects = vec![block(0.35, 0.0, 0.1), block(0.4, 0.1, -0.2)];
    let h = cfg.action.horizon;
    let target = ActionTarget {
        poses: vec![vec![obs.proprio[0].ee_pose_base; h]],
        gripper_open: vec![vec![1.0; h]],
        joints: Vec::new(),
    };
    let loss = m.action_loss(&obs, &target, 9).unwrap();
    let grads = loss.total.backward().unwrap();
    let data = varmap.data().lock().unwrap();
    let w = &data["objects.proj.weight"];
    let g = grads
        .get(w.as_tensor())
        .expect("a gradient reaches the object tokens");
    let norm = g
        .sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(norm > 0.0, "zero gradient on objects.proj.weight");
}
