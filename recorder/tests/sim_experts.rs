//! Each scripted expert succeeds on at least 9 of 10 seeds of its task, and each task's
//! success predicate is false on every seed's starting layout (so a predicate that is always
//! true fails here).

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::{Task, run_scripted};
use geomvla_recorder::station::StationConfig;

fn success_count(task: Task) -> (usize, Vec<String>) {
    let station = StationConfig::builtin_sim().unwrap();
    let mut ok = 0;
    let mut notes = Vec::new();
    for seed in 0..10 {
        let mut at_start = None;
        let out = run_scripted(&station, task, seed, 5000, |t| {
            if t.step == 1 {
                at_start = Some(task.success(t.world));
            }
        });
        assert_eq!(
            at_start,
            Some(false),
            "{task} seed {seed}: the starting layout already counts as a success"
        );
        if out.success {
            ok += 1;
        } else {
            notes.push(format!(
                "seed {seed}: {:?} after {} steps",
                out.expert_failure, out.steps
            ));
        }
    }
    (ok, notes)
}

macro_rules! expert_test {
    ($name:ident, $task:expr) => {
        #[test]
        fn $name() {
            let (ok, notes) = success_count($task);
            assert!(ok >= 9, "{}: {ok}/10 succeeded: {notes:#?}", $task);
        }
    };
}

expert_test!(insert_marker_expert, Task::InsertMarker);
expert_test!(stack_blocks_expert, Task::StackBlocks);
expert_test!(place_bottles_expert, Task::PlaceBottles);
expert_test!(stand_bottle_expert, Task::StandBottle);
expert_test!(transfer_marker_expert, Task::TransferMarker);
expert_test!(uncap_marker_expert, Task::UncapMarker);
expert_test!(rank_by_color_expert, Task::RankByColor);
expert_test!(place_in_triangle_expert, Task::PlaceInTriangle);
