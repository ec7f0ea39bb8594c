//! `geomvla eval views`: each held-out layout's views swapped in for another's move the
//! predicted chunk, the demonstrations' difference is measured beside it, and fewer than two
//! layouts are refused.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod gui_common;

use geomvla_app::commands::eval::{EvalCommand, EvalDataArgs, run};
use geomvla_app::commands::record::record;
use geomvla_app::recording::SessionOptions;

#[test]
fn swapped_views_move_the_prediction_and_one_layout_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let station = gui_common::write_small_station(dir.path());
    let session = dir.path().join("session");
    for seed in [1, 2] {
        record(SessionOptions {
            seed,
            station: Some(station.clone()),
            episode_time: 1.0,
            fast: true,
            ..SessionOptions::scripted("stack_blocks", session.clone())
        })
        .unwrap();
    }
    let ckpt = dir.path().join("tiny");
    geomvla_model::checkpoint::init_random("tiny", 0, &ckpt).unwrap();
    let args = |data: std::path::PathBuf| EvalDataArgs {
        policy: Some(ckpt.clone()),
        data: vec![data],
        frame_stride: 10,
        seed: 0,
        mismatched: None,
    };
    let out: serde_json::Value =
        serde_json::from_str(&run(EvalCommand::Views(args(session.clone()))).unwrap()).unwrap();
    assert_eq!(out["episodes"], 2);
    let n = out["sample_indices"].as_u64().unwrap();
    assert!(n >= 2, "{out}");
    assert_eq!(out["per_index"].as_array().unwrap().len() as u64, n);
    // Random weights still respond to what the cameras show; the two layouts' demonstrations
    // go different ways.
    let shift = out["mean_swapped_endpoint_shift_mm"].as_f64().unwrap();
    let demo = out["mean_demo_displacement_difference_mm"]
        .as_f64()
        .unwrap();
    assert!(shift > 0.01 && demo > 0.01, "{out}");
    assert!(out["mean_own_endpoint_error_mm"].as_f64().unwrap() > 0.0);

    let one = session.join("episode_000000.mcap");
    let e = format!("{:#}", run(EvalCommand::Views(args(one))).unwrap_err());
    assert!(e.contains("at least two") && e.contains("gave 1"), "{e}");
}
