//! Stage two learns an episode: the `tiny` policy with the `sim` preset's action denoiser
//! (16-step chunks relative to the current pose), trained with the action loss on the samples
//! of one recorded simulator episode, lowers its action loss at least 10× and replays that
//! episode within 10 mm of what the demonstrator did, under half the error of holding still.
//! (A policy that ignores its observation cannot: the chunk of a model that learned only the
//! average motion is further from the demonstration than not moving at all.)

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

use candle_core::Device;
use geomvla_model::action::ActionMode;
use geomvla_model::checkpoint::random_weights;
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::train::{Sample, Stage, StatsUpdate, TrainOptions, Trainer, apply_stats};
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::runtime::replay::{ReplayOptions, replay};
use geomvla_viewer::runtime::runner::PolicyRunner;
use geomvla_viewer::training_samples::{ActionSource, SampleOptions, TrackSource, episode_samples};

mod train_common;

/// Steps of the seeded run.
const STEPS: usize = 800;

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
    let opts = SampleOptions {
        views: cfg.views.clone(),
        arms: 1,
        action_horizon: cfg.action.horizon,
        anchor_grid: cfg.trajectory.anchor_grid,
        track_horizon: cfg.trajectory.horizon,
        track_stride: 3,
        frame_stride: 1,
        tracks: TrackSource::None,
        actions: ActionSource::Follower,
    };
    let samples = episode_samples(&episode, &opts).unwrap();
    assert!(samples.len() > 40, "{} samples", samples.len());
    apply_stats(&mut cfg, &samples, StatsUpdate::All);
    let (_, init) = random_weights(&cfg, 0, &Device::Cpu).unwrap();
    let options = TrainOptions {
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
    };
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
