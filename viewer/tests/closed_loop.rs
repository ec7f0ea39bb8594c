//! The closed loop on the simulated station: chunk steps become joint targets through IK,
//! every executed step stays within the joint limits, and the run logs what it did.

mod fixture;

use fixture::*;
use geomvla_recorder::sim::{SimWorld, Task};
use geomvla_viewer::closed_loop::{RunOptions, joint_targets, run_sim};
use geomvla_viewer::debug_frame::EePathStep;
use geomvla_viewer::policy_runner::PolicyRunner;
use geomvla_viewer::rerun_log::{FrameLogOptions, Logger, SinkSpec, blueprint, open_sink};

#[test]
fn a_chunk_step_at_a_reachable_pose_gives_back_its_joints() {
    let station = small_station();
    let world = SimWorld::new(station.clone(), Task::StackBlocks.layout(0));
    let arm = &station.arms[0];
    let mut q = world.joint_state(0).position;
    q[0] += 0.1;
    q[1] += 0.05;
    q[4] -= 0.1;
    let q6: [f64; 6] = std::array::from_fn(|i| q[i]);
    let step = EePathStep {
        pose: arm.t_base_arm * arm.follower.ee_pose(&q6),
        gripper_open: 0.0,
    };
    let (target, exact) = joint_targets(arm, &world.joint_state(0).position, &step);
    assert!(exact);
    for i in 0..6 {
        assert!(
            (target[i] - q[i]).abs() < 1e-3,
            "joint {i}: {} vs {}",
            target[i],
            q[i]
        );
    }
    assert!((target[6] - arm.gripper.follower_close).abs() < 1e-12);
}

#[test]
fn a_closed_loop_run_stays_within_limits_and_logs_every_step() {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();
    let opened = open_sink(&SinkSpec::Memory, "run", blueprint(&[], &[])).unwrap();
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), 64);
    let options = RunOptions {
        episodes: 1,
        seed: 4,
        max_steps: 8,
        execute: Some(2),
        ..RunOptions::default()
    };
    let mut seen = Vec::new();
    let outcomes = run_sim(
        &station,
        Task::StackBlocks,
        &policy,
        Some(&logger),
        &options,
        |o| seen.push(o.clone()),
    )
    .unwrap();
    let stats = logger.finish().unwrap();
    assert_eq!(outcomes, seen);
    let o = &outcomes[0];
    assert!(!o.success, "random weights do not stack blocks");
    // 2 steps of each chunk, then a new query (a view without depth is left out of a query;
    // only an observation without depth anywhere would stop the episode).
    assert!(o.queries >= 1);
    assert_eq!(o.steps, 2 * o.queries);
    assert_eq!(o.aborted.is_none(), o.steps == 8, "{:?}", o.aborted);
    // One full frame per query, a robot-only frame after each executed step, and the refused
    // observation when the episode stopped.
    assert_eq!(stats.dropped, 0);
    assert_eq!(
        stats.logged as usize,
        3 * o.queries + usize::from(o.aborted.is_some())
    );
    let chunks = chunks(&opened.memory.unwrap().take());
    assert!(!chunks.is_empty());
    // The follower never left its limits (the world clamps every command).
    let world_limits = SimWorld::new(station.clone(), Task::StackBlocks.layout(4))
        .limits(0)
        .to_owned();
    let scalar = rerun::Scalars::descriptor_scalars().component;
    for (j, name) in geomvla_recorder::arm::JOINT_NAMES.iter().enumerate() {
        let entity = geomvla_viewer::rerun_log::paths::joint_scalar("right", name);
        for c in chunks
            .iter()
            .filter(|c| c.entity_path().to_string().trim_start_matches('/') == entity)
        {
            for v in c.iter_component::<rerun::components::Scalar>(scalar) {
                let x = v[0].0.0;
                assert!(
                    x >= world_limits.lower[j] - 1e-9 && x <= world_limits.upper[j] + 1e-9,
                    "{name} = {x}"
                );
            }
        }
    }
}

/// The closed-loop executor is not what stands between a policy and success: a policy that
/// predicts exactly the demonstrated chunk (the follower's recorded end-effector poses and
/// binarised gripper over the next 16 steps, as training targets are built) succeeds when
/// its chunks go through the same IK, joint-limit and step clamps as `geomvla run`.
#[test]
fn demonstrated_chunks_executed_in_closed_loop_succeed() {
    use geomvla_recorder::sim::run_scripted;
    use geomvla_recorder::station::StationConfig;
    let station = StationConfig::builtin_sim().unwrap();
    let arm = &station.arms[0];
    let task = Task::StackBlocks;
    let mut successes = 0;
    let seeds = [0u64, 1, 2];
    for seed in seeds {
        let mut demo = Vec::new();
        let rollout = run_scripted(&station, task, seed, 3000, |t| {
            let q = t.world.joint_state(0).position;
            let open = arm.gripper.follower_normalize(q[6]) > 0.5;
            demo.push(EePathStep {
                pose: t.world.ee_pose(0),
                gripper_open: if open { 1.0 } else { 0.0 },
            });
        });
        assert!(rollout.success, "the scripted expert solves seed {seed}");
        let mut world = SimWorld::new(station.clone(), task.layout(seed));
        let limits = *world.limits(0);
        let mut last = world.joint_state(0).position;
        let mut i = 0;
        while i < demo.len() && !task.success(&world) {
            let chunk = &demo[i..(i + 16).min(demo.len())];
            for step in chunk {
                let now = world.joint_state(0).position;
                let (target, _) = joint_targets(arm, &now, step);
                let target = limits.clamp_step(&last, &target);
                world.command(0, &target);
                last = target;
                world.step();
            }
            i += chunk.len();
        }
        // Let the last command settle.
        for _ in 0..50 {
            world.command(0, &last);
            world.step();
        }
        eprintln!("seed {seed}: {} after {} steps", task.success(&world), i);
        successes += usize::from(task.success(&world));
    }
    assert_eq!(successes, seeds.len());
}
