//! Training checkpoints resume exactly: N steps, a save, a resume and N more steps give the
//! same weights and AdamW moments as 2N steps in one run (both stages and the semantic
//! stage), and a saved
//! checkpoint loads as a trained policy; and any number of worker threads gives the weights of
//! one.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod policy_common;

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use candle_core::{Device, Tensor};
use geomvla_model::checkpoint::{self, random_weights};
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::observation::Observation;
use geomvla_model::policy::ActionTarget;
use geomvla_model::semantic::{PatchClass, PatchLabels, cell_fractions};
use geomvla_model::train::{METRICS_FILE, Sample, SampleOrigin, Stage, TrainOptions, Trainer};
use geomvla_model::trajectory::TrackTarget;
use nalgebra::Translation3;
use policy_common::tiny_observation;

fn samples(cfg: &GeomVlaConfig) -> Vec<Sample> {
    let (n, h) = (cfg.trajectory.num_anchors(), cfg.trajectory.horizon);
    (0..3)
        .map(|i| {
            let mut obs = tiny_observation();
            obs.proprio[0].ee_pose_base =
                Translation3::new(0.01 * i as f64, 0.0, 0.0) * obs.proprio[0].ee_pose_base;
            let ee = obs.proprio[0].ee_pose_base;
            Sample {
                origin: SampleOrigin {
                    episode: "synthetic".into(),
                    frame: i,
                },
                action: ActionTarget {
                    poses: vec![
                        (1..=cfg.action.horizon)
                            .map(|k| Translation3::new(0.0, 0.01 * k as f64, 0.0) * ee)
                            .collect(),
                    ],
                    gripper_open: vec![vec![1.0; cfg.action.horizon]],
                    joints: Vec::new(),
                },
                tracks: Some(TrackTarget {
                    anchors: n,
                    horizon: h,
                    increments: (0..n * h)
                        .map(|j| [0.002 * (j % 3) as f32, 0.0, -0.001])
                        .collect(),
                    mask: (0..n * h).map(|j| (j % 5 != 0) as u8 as f32).collect(),
                }),
                patch_labels: Some(patch_labels(&obs, cfg.florence2.patch_grid(), i)),
                observation: obs,
            }
        })
        .collect()
}

/// Synthetic semantic targets: table below the horizon, a block whose place depends on `i`.
fn patch_labels(obs: &Observation, grid: usize, i: usize) -> PatchLabels {
    let views = obs
        .views
        .iter()
        .map(|v| {
            let (w, h) = (v.width as usize, v.height as usize);
            let classes: Vec<u8> = (0..w * h)
                .map(|p| {
                    let (x, y) = (p % w, p / w);
                    if y < h / 3 {
                        PatchClass::Nothing
                    } else if (x / 8 + i).is_multiple_of(4) && y > h / 2 {
                        PatchClass::Object(0)
                    } else {
                        PatchClass::Table
                    }
                    .index() as u8
                })
                .collect();
            cell_fractions(&classes, w, h, grid)
        })
        .collect();
    PatchLabels {
        grid,
        views,
        geometry: Vec::new(),
    }
}

fn options(stage: Stage, steps: usize) -> TrainOptions {
    TrainOptions {
        stage,
        steps,
        batch_size: 2,
        grad_accum: 2,
        lr: 1e-3,
        warmup: 2,
        lr_floor: 0.1,
        weight_decay: 0.01,
        clip_norm: 1.0,
        seed: 11,
        checkpoint_every: 0,
        freeze_vlm: false,
        // Noise on the proprioception is a function of (seed, step, slot) too.
        proprio_noise_m: 0.005,
        frozen_vision_stages: 0,
        frozen_trajectory: false,
        feature_noise: 0.0,
    }
}

fn assert_same(
    a: &std::collections::HashMap<String, Tensor>,
    b: &std::collections::HashMap<String, Tensor>,
) {
    assert_eq!(a.len(), b.len());
    for (name, t) in a {
        let u = &b[name];
        let x = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let y = u.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(x == y, "tensor {name} differs after resuming");
    }
}

#[test]
fn n_steps_and_a_resume_equal_2n_steps_in_one_run() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let data = samples(&cfg);
    let (_, init) = random_weights(&cfg, 3, &Device::Cpu).unwrap();
    let stop = AtomicBool::new(false);
    let prov = BTreeMap::new();
    for stage in [Stage::Trajectory, Stage::Policy, Stage::Semantic] {
        let dir = tempfile::tempdir().unwrap();
        // 2N = 4 steps in one run.
        let mut one =
            Trainer::new(cfg.clone(), &init, options(stage, 4), false, &Device::Cpu).unwrap();
        one.run(&data, &dir.path().join("one"), &prov, &stop, |_| {})
            .unwrap();
        // N = 2 steps of a 4-step run, saved as if stopped, then resumed for 2 more.
        let split = dir.path().join("split");
        let mut first =
            Trainer::new(cfg.clone(), &init, options(stage, 4), false, &Device::Cpu).unwrap();
        for _ in 0..2 {
            first.train_step(&data).unwrap();
        }
        first.save(&split, data.len(), &prov).unwrap();
        drop(first);
        let (mut resumed, record) = Trainer::resume(&split, &Device::Cpu).unwrap();
        assert_eq!((record.step, resumed.step()), (2, 2));
        resumed.run(&data, &split, &prov, &stop, |_| {}).unwrap();
        assert_eq!(resumed.step(), 4);
        assert_same(&one.tensors(), &resumed.tensors());
        // The weights moved, and only those the stage trains.
        let after = one.tensors();
        let moved = |prefix: &str| {
            after
                .iter()
                .filter(|(k, _)| k.starts_with(prefix))
                .any(|(k, t)| {
                    let a = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                    let b = init[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
                    a != b
                })
        };
        assert_eq!(moved("trajectory."), stage != Stage::Semantic, "{stage:?}");
        assert_eq!(moved("action."), stage == Stage::Policy, "{stage:?}");
        assert!(moved("florence2."), "{stage:?}");
        assert_eq!(
            after.keys().any(|k| k.starts_with("semantic.")),
            stage == Stage::Semantic,
            "{stage:?}"
        );
        // The metrics of the resumed run hold every step once.
        let csv = std::fs::read_to_string(split.join(METRICS_FILE)).unwrap();
        let steps: Vec<&str> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(
            steps,
            ["3", "4"],
            "rows 1-2 were taken by train_step outside run"
        );
        // A training checkpoint is a trained policy checkpoint.
        let ckpt = checkpoint::load(&dir.path().join("one"), &Device::Cpu).unwrap();
        assert!(ckpt.trained);
        ckpt.model.step(&data[0].observation, 0).unwrap();
    }
}

/// Computing a step's samples on several worker threads changes nothing but the speed: the
/// weights after the same steps are bit-identical to one worker's, in both stages.
#[test]
fn worker_threads_give_the_same_weights_as_one() {
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let data = samples(&cfg);
    let (_, init) = random_weights(&cfg, 5, &Device::Cpu).unwrap();
    for stage in [Stage::Trajectory, Stage::Policy, Stage::Semantic] {
        let run = |workers: usize| {
            let mut t = Trainer::new(cfg.clone(), &init, options(stage, 3), false, &Device::Cpu)
                .unwrap()
                .with_workers(workers);
            for _ in 0..3 {
                t.train_step(&data).unwrap();
            }
            t.tensors()
        };
        let one = run(1);
        for workers in [2, 3] {
            assert_same(&one, &run(workers));
        }
        // The steps did move the weights (the comparison is not between two initialisations).
        // A head the stage adds (the semantic classifier and regressor) starts at zero.
        let values = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(one.iter().any(|(k, t)| match init.get(k) {
            Some(i) => values(t) != values(i),
            None => values(t).iter().any(|&v| v != 0.0),
        }));
    }
}
