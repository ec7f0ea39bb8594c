//! The closed loop on the simulated station: chunk steps become joint targets through IK,
//! every command stays within the follower's limits and per-tick step (and moves in by at
//! most a step from outside them), a non-finite IK answer holds the follower, and the run
//! logs what it did.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod fixture;

use fixture::*;
use geomvla_recorder::clock::Pacing;
use geomvla_recorder::devices::robot::{Robot, SimRobot};
use geomvla_recorder::sim::{SimWorld, Task};
use geomvla_recorder::station::arm::{ArmError, JOINTS, JointLimits, JointState};
use geomvla_viewer::cloud::step_cameras;
use geomvla_viewer::debug_frame::EePathStep;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::rerun_log::{FrameLogOptions, Logger, SinkSpec, blueprint, open_sink};
use geomvla_viewer::runtime::closed_loop::{
    CameraFeed, EpisodeOutcome, LoopRobot, RunOptions, SimFrames, joint_targets, run_episode,
    run_sim,
};
use geomvla_viewer::runtime::runner::PolicyRunner;
use nalgebra::Isometry3;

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
fn a_closed_loop_run_logs_every_step() {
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
    // Every logged joint angle is a finite measured position (the loop's own clamps are
    // tested on its commands below: the world clamps whatever it is sent).
    let scalar = rerun::Scalars::descriptor_scalars().component;
    let mut logged = 0;
    for name in geomvla_recorder::station::arm::JOINT_NAMES {
        let entity = geomvla_viewer::rerun_log::paths::joint_scalar("right", name);
        for c in chunks
            .iter()
            .filter(|c| c.entity_path().to_string().trim_start_matches('/') == entity)
        {
            for v in c.iter_component::<rerun::components::Scalar>(scalar) {
                assert!(v[0].0.0.is_finite(), "{name} = {}", v[0].0.0);
                logged += 1;
            }
        }
    }
    assert!(logged > 0);
}

/// A policy built for the privileged-state diagnostic reads the simulator's task-object poses
/// at every query: without them its first query would be refused.
#[test]
fn the_closed_loop_gives_a_privileged_policy_the_task_objects() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("privileged");
    let cfg = geomvla_model::config::GeomVlaConfig::preset("tiny")
        .unwrap()
        .with_privileged_objects(2);
    geomvla_model::checkpoint::init_random_config(&cfg, 7, &ckpt).unwrap();
    let policy = PolicyRunner::load(ckpt).unwrap();
    let options = RunOptions {
        episodes: 1,
        seed: 4,
        max_steps: 4,
        execute: Some(2),
        ..RunOptions::default()
    };
    let outcomes = run_sim(
        &small_station(),
        Task::StackBlocks,
        &policy,
        None,
        &options,
        |_| {},
    )
    .unwrap();
    let o = &outcomes[0];
    assert!(o.queries >= 1, "{:?}", o.aborted);
    assert!(
        o.aborted
            .as_ref()
            .is_none_or(|a| !a.contains("task objects")),
        "{:?}",
        o.aborted
    );
}

/// The simulated follower behind a probe: it reports `limits` (narrower than the world's, as
/// a rig with a tight range), records every command the closed loop sends, and from the
/// `nan_reads_after`-th command on reads its shoulder as NaN (a broken encoder reading).
struct Probe {
    inner: SimRobot,
    limits: JointLimits,
    commands: Vec<[f64; JOINTS]>,
    nan_reads_after: Option<usize>,
}

impl Robot for Probe {
    fn arm_name(&self) -> &str {
        self.inner.arm_name()
    }
    fn limits(&self) -> JointLimits {
        self.limits
    }
    fn read(&mut self) -> Result<JointState, ArmError> {
        let mut s = self.inner.read()?;
        if self
            .nan_reads_after
            .is_some_and(|n| self.commands.len() >= n)
        {
            s.position[1] = f64::NAN;
        }
        Ok(s)
    }
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError> {
        self.commands.push(*target);
        self.inner.command(target)
    }
    fn step(&mut self) {
        self.inner.step();
    }
    fn world(&self) -> Option<&SimWorld> {
        self.inner.world()
    }
    fn ee_pose(&self, state: &JointState) -> Option<Isometry3<f64>> {
        self.inner.ee_pose(state)
    }
}

fn run_probe(probe: &mut Probe, steps: usize, execute: usize) -> EpisodeOutcome {
    let options = RunOptions {
        episodes: 1,
        seed: 4,
        max_steps: steps,
        execute: Some(execute),
        ..RunOptions::default()
    };
    run_probe_with(probe, &options)
}

fn run_probe_with(probe: &mut Probe, options: &RunOptions) -> EpisodeOutcome {
    let dir = tempfile::tempdir().unwrap();
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let station = small_station();
    let mut frames = SimFrames::default();
    let mut r = LoopRobot {
        robot: probe,
        frames: &mut frames,
        events: None,
        pacing: Pacing::Simulated,
        station: &station,
    };
    run_episode(
        &mut r,
        &policy,
        None,
        options,
        Task::StackBlocks.instruction(),
        4,
        &mut 0,
        &|_| None,
    )
    .unwrap()
}

/// A follower whose limits lie a little above its start pose on every arm joint (below it on
/// the gripper), in a band too narrow for any policy target: every command moves toward the
/// limits by at most the step (one control period of the URDF velocity), gets in within
/// three ticks and stays in, whatever the policy asks.
#[test]
fn every_command_of_the_closed_loop_stays_within_the_followers_limits_and_step() {
    let station = small_station();
    let inner = SimRobot::new(station, Task::StackBlocks, 4);
    let world = inner.limits();
    let start = inner.world().unwrap().joint_state(0).position;
    let mut limits = world;
    for (i, q) in start.iter().enumerate() {
        let (lo, hi) = if i < 6 { (0.15, 0.16) } else { (-0.26, -0.25) };
        limits.lower[i] = q + lo;
        limits.upper[i] = q + hi;
        assert!(limits.lower[i] > world.lower[i] && limits.upper[i] < world.upper[i]);
    }
    let mut probe = Probe {
        inner,
        limits,
        commands: Vec::new(),
        nan_reads_after: None,
    };
    let o = run_probe(&mut probe, 12, 3);
    assert_eq!((o.steps, o.aborted.as_deref()), (12, None));
    assert_eq!(probe.commands.len(), 12);
    let outside = |i: usize, x: f64| (x - x.clamp(limits.lower[i], limits.upper[i])).abs();
    let mut prev = start;
    for (k, c) in probe.commands.iter().enumerate() {
        for i in 0..JOINTS {
            let step = (c[i] - prev[i]).abs();
            assert!(
                step <= limits.max_step[i] + 1e-9,
                "command {k} joint {i}: step {step} > {}",
                limits.max_step[i]
            );
            let (before, after) = (outside(i, prev[i]), outside(i, c[i]));
            assert!(
                after == 0.0 || after < before,
                "command {k} joint {i}: {} -> {} is not toward [{}, {}]",
                prev[i],
                c[i],
                limits.lower[i],
                limits.upper[i]
            );
            if k >= 2 {
                assert_eq!(after, 0.0, "command {k} joint {i}: {} still outside", c[i]);
            }
        }
        prev = *c;
    }
    // The world was told exactly that (its own, wider limits left it as it was).
    assert_eq!(probe.inner.world().unwrap().arms[0].target, prev);
}

/// Temporal ensembling queries the policy at every step. With a decay so large that newer
/// chunks weigh nothing it follows the oldest chunk: its commands over the first chunk are
/// those of executing that chunk whole. With no decay it averages in the newer chunks.
#[test]
fn temporal_ensembling_queries_every_step_and_weights_the_oldest_chunk_first() {
    let station = small_station();
    let run = |execute: Option<usize>, ensemble: Option<f64>, steps: usize| {
        let inner = SimRobot::new(station.clone(), Task::StackBlocks, 4);
        let limits = inner.limits();
        let mut probe = Probe {
            inner,
            limits,
            commands: Vec::new(),
            nan_reads_after: None,
        };
        let options = RunOptions {
            episodes: 1,
            seed: 4,
            max_steps: steps,
            execute,
            ensemble,
            ..RunOptions::default()
        };
        let o = run_probe_with(&mut probe, &options);
        assert_eq!((o.steps, o.aborted.as_deref()), (steps, None));
        (o, probe.commands)
    };
    // One whole chunk, executed open loop.
    let (whole, open_loop) = run(None, None, 64);
    let h = whole.steps / whole.queries;
    assert!(h >= 2 && whole.queries >= 2, "{whole:?}");
    let (oldest, followed) = run(None, Some(60.0), h);
    assert_eq!(oldest.queries, h, "one query per step");
    let (mean, averaged) = run(None, Some(0.0), h);
    assert_eq!(mean.queries, h);
    let gap = |a: &[f64; JOINTS], b: &[f64; JOINTS]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    for k in 0..h {
        assert!(gap(&followed[k], &open_loop[k]) < 1e-9, "step {k}");
    }
    assert!(
        gap(&averaged[0], &open_loop[0]) < 1e-9,
        "step 0 has one prediction"
    );
    let moved = (1..h)
        .map(|k| gap(&averaged[k], &open_loop[k]))
        .fold(0.0, f64::max);
    assert!(
        moved > 1e-6,
        "the newer chunks were not averaged in ({moved})"
    );
}

/// A follower that starts reading NaN after the first command: the IK seeded from it answers
/// NaN, which never becomes a command: the follower is told to hold its last target and the
/// episode ends saying why.
#[test]
fn a_non_finite_ik_answer_holds_the_follower_and_ends_the_episode() {
    let station = small_station();
    let inner = SimRobot::new(station, Task::StackBlocks, 4);
    let limits = inner.limits();
    let mut probe = Probe {
        inner,
        limits,
        commands: Vec::new(),
        nan_reads_after: Some(1),
    };
    let o = run_probe(&mut probe, 12, 4);
    let why = o.aborted.as_deref().unwrap_or_else(|| panic!("{o:?}"));
    assert!(
        why.contains("non-finite IK joint target shoulder = NaN"),
        "{why}"
    );
    assert_eq!(o.steps, 1);
    assert_eq!(probe.commands.len(), 2, "{:?}", probe.commands);
    assert_eq!(
        probe.commands[1], probe.commands[0],
        "the follower must hold"
    );
    assert!(probe.commands.iter().flatten().all(|v| v.is_finite()));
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

/// The simulated closed loop shows a policy the images an episode stores: at the first step
/// of a recorded layout its camera frames are the recording's, colour byte for byte (through
/// the writer's JPEG codec) and depth exactly. The raw renders are not.
#[test]
fn the_closed_loop_sees_the_cameras_as_an_episode_records_them() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.3);
    let source = EpisodeSource::open(&episode).unwrap();
    let recorded = step_cameras(source.step(0)).unwrap();
    // The fixture records layout seed 3.
    let mut robot = SimRobot::new(source.station().clone(), Task::StackBlocks, 3);
    let state = robot.read().unwrap();
    assert_eq!(state.position, source.step(0).arms[0].follower.position);
    let seen = SimFrames::default().frames(&robot, &state).unwrap();
    let raw = SimFrames::raw().frames(&robot, &state).unwrap();
    assert_eq!(seen.len(), recorded.len());
    for ((r, s), w) in recorded.iter().zip(&seen).zip(&raw) {
        assert_eq!(r.name, s.name);
        assert!(
            r.rgb == s.rgb,
            "{}: colour differs from the recording",
            r.name
        );
        assert!(r.depth_mm == s.depth_mm, "{}: depth differs", r.name);
        assert!(
            r.rgb != w.rgb,
            "{}: the raw render is already the recording",
            r.name
        );
    }
}
