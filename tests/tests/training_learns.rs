//! Stage two learns an episode: the `tiny` policy with the `sim` preset's action denoiser
//! (16-step chunks relative to the current pose), trained with the action loss on the samples
//! of one recorded simulator episode, lowers its action loss at least 10× and replays that
//! episode within 10 mm of what the demonstrator did, under half the error of holding still.
//! (A policy that ignores its observation cannot: the chunk of a model that learned only the
//! average motion is further from the demonstration than not moving at all.) And the semantic
//! stage teaches Florence-2's tokens which patches show the block.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use candle_core::Device;
use geomvla_model::action::ActionMode;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::semantic::geometry::GeometryErrors;
use geomvla_model::semantic::{PatchClass, SEMANTIC_CLASSES, SemanticHead};
use geomvla_model::train::{Sample, Stage, StatsUpdate, TrainOptions, Trainer, apply_stats};
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::runtime::replay::{ReplayOptions, replay};
use geomvla_viewer::runtime::runner::PolicyRunner;
use geomvla_viewer::training_samples::{ActionSource, SampleOptions, TrackSource, episode_samples};

mod train_common;

/// Steps of the seeded run.
const STEPS: usize = 800;

/// `cfg`'s views and chunk, every `frame_stride`-th frame, the follower's actions, no tracks.
fn sample_options(
    cfg: &GeomVlaConfig,
    frame_stride: usize,
    patch_grid: Option<usize>,
) -> SampleOptions {
    SampleOptions {
        views: cfg.views.clone(),
        arms: 1,
        action_horizon: cfg.action.horizon,
        anchor_grid: cfg.trajectory.anchor_grid,
        track_horizon: cfg.trajectory.horizon,
        track_stride: 3,
        frame_stride,
        tracks: TrackSource::None,
        actions: ActionSource::Follower,
        patch_grid,
        objects: false,
    }
}

/// The seeded stage-two run of the action test: `STEPS` steps of 4 samples, Florence-2 frozen.
fn stage_two_options() -> TrainOptions {
    TrainOptions {
        stage: Stage::Policy,
        steps: STEPS,
        batch_size: 4,
        grad_accum: 1,
        lr: 2e-3,
        warmup: 50,
        lr_floor: 0.05,
        weight_decay: 0.0,
        clip_norm: 1.0,
        seed: 0,
        checkpoint_every: 0,
        freeze_vlm: true,
        proprio_noise_m: 0.0,
        frozen_vision_stages: 0,
        frozen_trajectory: false,
        feature_noise: 0.0,
    }
}

fn mean_loss(trainer: &Trainer, samples: &[Sample]) -> f64 {
    samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            trainer
                .model()
                .action_loss(&s.observation, &s.action, 1000 + i as u64)
                .unwrap()
                .total
                .to_scalar::<f32>()
                .unwrap() as f64
        })
        .sum::<f64>()
        / samples.len() as f64
}

#[test]
fn stage_two_on_one_episode_learns_its_actions() {
    let dir = tempfile::tempdir().unwrap();
    let episode = train_common::record_small_episode(dir.path(), 2);

    // The `sim` preset's action denoiser: 16-step chunks relative to the current pose.
    let mut cfg = GeomVlaConfig::preset("tiny").unwrap();
    cfg.action = GeomVlaConfig::preset("sim").unwrap().action;
    assert_eq!(cfg.action.mode, ActionMode::CurrentRelative);
    let opts = sample_options(&cfg, 1, None);
    let samples = episode_samples(&episode, &opts).unwrap();
    assert!(samples.len() > 40, "{} samples", samples.len());
    apply_stats(&mut cfg, &samples, StatsUpdate::All);
    let (_, init) = random_weights(&cfg, 0, &Device::Cpu).unwrap();
    let options = stage_two_options();
    let mut trainer = Trainer::new(cfg, &init, options, false, &Device::Cpu).unwrap();
    let before = mean_loss(&trainer, &samples);
    let ckpt = dir.path().join("trained");
    trainer
        .run(
            &samples,
            &ckpt,
            &BTreeMap::new(),
            &AtomicBool::new(false),
            |_| {},
        )
        .unwrap();
    let after = mean_loss(&trainer, &samples);
    assert!(
        after * 10.0 <= before,
        "action loss {before:.3} → {after:.3}"
    );

    let source = EpisodeSource::open(&episode).unwrap();
    let policy = PolicyRunner::load(&ckpt)
        .unwrap()
        .with_display_trajectories(false);
    let options = ReplayOptions {
        every: policy.horizon(),
        query_every: None,
        speed: None,
        seed: 0,
        cloud_stride: 16,
    };
    let summary = replay(&source, Some(&policy), None, &options, |_, _| {}).unwrap();
    let e = summary.mean_error().unwrap();
    let still = summary.mean_holding_still_error().unwrap();
    let said = format!(
        "replay error {:.1} mm, {:.1} deg, gripper {:.3}; holding still {:.1} mm (loss {before:.3} → {after:.3})",
        e.translation_m * 1e3,
        e.rotation_deg,
        e.gripper,
        still.translation_m * 1e3
    );
    eprintln!("{said}");
    assert!(e.translation_m < 0.010, "{said}");
    assert!(e.translation_m < 0.5 * still.translation_m, "{said}");
}

/// The semantic stage teaches Florence-2's patch tokens where the block is: after a seeded run
/// on one episode's body-id labels, the classifier gives the red block's class several times
/// the probability in the cells that show it than in those that do not (the zero-initialised
/// head starts at the same probability everywhere), its cross-entropy halves, and the geometry
/// regressor points the objects' cells nearer their centres than "here" does.
#[test]
fn the_semantic_stage_learns_which_patches_show_the_block() {
    let dir = tempfile::tempdir().unwrap();
    let episode = train_common::record_small_episode(dir.path(), 2);
    let cfg = GeomVlaConfig::preset("tiny").unwrap();
    let grid = cfg.florence2.patch_grid();
    let opts = sample_options(&cfg, 2, Some(grid));
    let samples = episode_samples(&episode, &opts).unwrap();
    let (_, init) = random_weights(&cfg, 0, &Device::Cpu).unwrap();
    let options = TrainOptions {
        stage: Stage::Semantic,
        steps: 150,
        batch_size: 2,
        lr: 5e-3,
        warmup: 10,
        lr_floor: 0.1,
        freeze_vlm: false,
        ..stage_two_options()
    };
    let mut trainer = Trainer::new(cfg.clone(), &init, options, false, &Device::Cpu).unwrap();
    // (cross-entropy, P(red block) in cells showing it, P(red block) elsewhere), over the episode.
    let measure = |trainer: &Trainer| {
        let w = trainer.tensors();
        let head = SemanticHead::from_checkpoint(&w, cfg.florence2.hidden_size())
            .unwrap()
            .unwrap();
        let (mut ce, mut on, mut off) = (0.0, Vec::new(), Vec::new());
        let mut geometry = GeometryErrors::default();
        for s in &samples {
            let labels = s.patch_labels.as_ref().unwrap();
            let l = trainer
                .model()
                .semantic_loss(&s.observation, labels, &head)
                .unwrap();
            ce += l.classes.to_scalar::<f32>().unwrap() as f64 / samples.len() as f64;
            l.geometry_errors.iter().for_each(|e| geometry.add(e));
            let logits = trainer
                .model()
                .semantic_logits(&s.observation, &head)
                .unwrap();
            let logits = logits.to_vec3::<f32>().unwrap();
            for (v, target) in labels.views.iter().enumerate() {
                let target = target.as_ref().unwrap();
                for (cell, l) in logits[v].iter().enumerate() {
                    let shown = target[cell * SEMANTIC_CLASSES + PatchClass::Object(0).index()];
                    let z: f64 = l.iter().map(|&x| (x as f64).exp()).sum();
                    let red = (l[PatchClass::Object(0).index()] as f64).exp() / z;
                    if shown > 0.05 {
                        on.push(red);
                    } else if shown == 0.0 {
                        off.push(red);
                    }
                }
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(!on.is_empty(), "no cell shows the block");
        (
            ce,
            mean(&on),
            mean(&off),
            geometry.mean_offset_cells().unwrap(),
        )
    };
    let before = measure(&trainer);
    trainer
        .run(
            &samples,
            &dir.path().join("semantic"),
            &BTreeMap::new(),
            &AtomicBool::new(false),
            |_| {},
        )
        .unwrap();
    let after = measure(&trainer);
    let said = format!(
        "cross-entropy {:.3} → {:.3}; P(red block) where shown / elsewhere {:.3}/{:.3} → \
         {:.3}/{:.3}; centre offset error {:.3} → {:.3} cells",
        before.0, after.0, before.1, before.2, after.1, after.2, before.3, after.3
    );
    eprintln!("{said}");
    assert!((before.1 - before.2).abs() < 1e-6, "{said}");
    assert!(after.0 * 2.0 <= before.0, "{said}");
    assert!(after.1 >= 3.0 * after.2, "{said}");
    assert!(after.3 <= 0.9 * before.3, "{said}");
}
