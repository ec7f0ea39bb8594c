//! The built-in trained policy (`assets/policy/sim_stack_blocks/`): it loads, predicts the
//! paper's 400 anchor trajectories, replays a held-out layout at least 10× closer to the
//! demonstration than an untrained checkpoint, and its closed-loop outcome on 5 unseen
//! layouts is the one stated here.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_app::policy_source::builtin_policy;
use geomvla_model::checkpoint;
use geomvla_recorder::sim::Task;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::runtime::closed_loop::{RunOptions, run_sim};
use geomvla_viewer::runtime::replay::{ReplayOptions, replay};
use geomvla_viewer::runtime::runner::PolicyRunner;

/// Closed-loop successes of the built-in policy on stack_blocks layouts 1000–1004, as
/// measured with `geomvla eval sim --episodes 10 --seed 1000` (0 of 10: it steers to a block,
/// its closest approach 6.3 cm on average, and held one for 694 steps once, but stacks none).
const CLOSED_LOOP_SUCCESSES: usize = 0;

fn replay_error_mm(source: &EpisodeSource, policy: &PolicyRunner) -> f64 {
    let options = ReplayOptions {
        every: policy.horizon(),
        query_every: None,
        speed: None,
        seed: 0,
        cloud_stride: 64,
    };
    replay(source, Some(policy), None, &options, |_, _| {})
        .unwrap()
        .mean_error()
        .unwrap()
        .translation_m
        * 1e3
}

#[test]
fn the_built_in_policy_is_trained_and_beats_an_untrained_one_on_unseen_layouts() {
    let policy = builtin_policy().unwrap().with_display_trajectories(false);
    let cfg = &policy.checkpoint().config;
    assert!(policy.trained());
    assert_eq!(cfg.preset, "sim");
    assert_eq!(
        (cfg.trajectory.num_anchors(), cfg.trajectory.horizon),
        (400, 15)
    );

    // A held-out layout (training used seeds 0–74), recorded on the built-in station.
    let dir = tempfile::tempdir().unwrap();
    let station = geomvla_recorder::station::StationConfig::builtin_sim().unwrap();
    let report = geomvla_app::commands::record::record(geomvla_app::recording::SessionOptions {
        seed: 1000,
        fast: true,
        ..geomvla_app::recording::SessionOptions::scripted(
            "stack_blocks",
            dir.path().join("session"),
        )
    })
    .unwrap();
    let episode = dir.path().join("session").join(&report.episodes[0].file);
    let source = EpisodeSource::open(&episode).unwrap();
    let trained = replay_error_mm(&source, &policy);
    checkpoint::init_random("tiny", 0, &dir.path().join("untrained")).unwrap();
    let untrained = PolicyRunner::load(dir.path().join("untrained"))
        .unwrap()
        .with_display_trajectories(false);
    let random = replay_error_mm(&source, &untrained);
    assert!(
        trained * 10.0 <= random,
        "built-in {trained:.1} mm vs untrained {random:.1} mm"
    );

    let outcomes = run_sim(
        &station,
        Task::StackBlocks,
        &policy,
        None,
        &RunOptions {
            episodes: 5,
            seed: 1000,
            max_steps: 900,
            ..RunOptions::default()
        },
        |_| {},
    )
    .unwrap();
    let ok = outcomes.iter().filter(|o| o.success).count();
    assert_eq!(ok, CLOSED_LOOP_SUCCESSES, "{outcomes:#?}");
    // The policy brings the wrist camera so close to the table that some queries have no
    // wrist depth: they go on with the front view, and no episode stops early.
    assert!(
        outcomes
            .iter()
            .all(|o| o.aborted.is_none() && o.steps == 900),
        "{outcomes:#?}"
    );
}
