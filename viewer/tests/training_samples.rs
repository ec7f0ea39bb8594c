//! Training samples from recorded episodes, their actions and their loading: action targets
//! are the follower's forward kinematics (or the leader's commands through the teleop
//! mapping), sessions and episodes load in order, and bad input is named. The samples' tracks
//! are tested in `training_samples_tracks.rs`.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod fixture;
mod training_samples_common;

use std::path::Path;

use fixture::*;
use geomvla_recorder::devices::leader::{Disturbance, ScriptedLeader};
use geomvla_recorder::episode::{EpisodeReader, Step};
use geomvla_recorder::sim::Task;
use geomvla_recorder::station::leader_to_follower;
use geomvla_viewer::training_samples::*;
use nalgebra::Vector3;
use training_samples_common::{
    ACTION_HORIZON, FRAME_STRIDE, episode, front_steps, options, recorded, sim_samples,
};

#[test]
fn action_targets_are_the_follower_kinematics_of_the_next_steps() {
    let samples = sim_samples();
    let rec = recorded();
    let station = small_station();
    let arm = &station.arms[0];
    let fk = |i: usize| {
        let q = rec.steps[i].arms[0].follower.position;
        let q6: [f64; 6] = std::array::from_fn(|j| q[j]);
        (
            arm.t_base_arm * arm.follower.ee_pose(&q6),
            arm.gripper.follower_normalize(q[6]).clamp(0.0, 1.0),
        )
    };
    let last = rec.steps.len() - 1;
    let (mut held, mut fractional) = (0, 0);
    let mut targets = [0; 2];
    for sample in samples {
        let t = sample.origin.frame;
        let i = rec.front[t];
        // Simulated frames are stamped with the tick they show: the step is at the frame.
        assert_eq!(rec.steps[i].stamp_ns, rec.front_stamp(t));
        let (pose, open) = fk(i);
        let proprio = &sample.observation.proprio[0];
        assert!((proprio.ee_pose_base.translation.vector - pose.translation.vector).norm() < 1e-12);
        assert!(proprio.ee_pose_base.rotation.angle_to(&pose.rotation) < 1e-9);
        assert_eq!(proprio.gripper_open, open);
        assert_eq!(
            sample.observation.instruction,
            Task::StackBlocks.instruction()
        );
        let target = &sample.action;
        assert_eq!(target.poses.len(), 1);
        assert_eq!(target.poses[0].len(), ACTION_HORIZON);
        for k in 1..=ACTION_HORIZON {
            let (pose, open) = fk((i + k).min(last));
            let got = &target.poses[0][k - 1];
            assert!(
                (got.translation.vector - pose.translation.vector).norm() < 1e-12
                    && got.rotation.angle_to(&pose.rotation) < 1e-9,
                "frame {t} step {k}"
            );
            let g = target.gripper_open[0][k - 1];
            assert_eq!(g, if open >= 0.5 { 1.0 } else { 0.0 });
            targets[g as usize] += 1;
            fractional += usize::from(open > 0.0 && open < 1.0 && open != 0.5);
        }
        held += usize::from(i + ACTION_HORIZON > last);
    }
    assert!(held > 0, "no sample reaches past the episode's end");
    assert!(
        targets[0] > 0 && targets[1] > 0 && fractional > 0,
        "closed / open targets {targets:?}, {fractional} from a partly open gripper"
    );
}

/// Tool position of follower joints `q` on the small station's arm.
fn tool_position(q: &[f64; 7]) -> Vector3<f64> {
    let arm = &small_station().arms[0];
    let q6: [f64; 6] = std::array::from_fn(|j| q[j]);
    (arm.t_base_arm * arm.follower.ee_pose(&q6))
        .translation
        .vector
}

/// Mean distance between the follower's tool and where the leader told it to be, over the
/// front frames of `steps`.
fn mean_leader_gap(steps: &[Step]) -> f64 {
    let gripper = small_station().arms[0].gripper;
    let front = front_steps(steps);
    let gaps: Vec<f64> = front
        .iter()
        .map(|&i| {
            let a = &steps[i].arms[0];
            let commanded = leader_to_follower(&a.leader.as_ref().unwrap().position, &gripper);
            (tool_position(&a.follower.position) - tool_position(&commanded)).norm()
        })
        .collect();
    gaps.iter().sum::<f64>() / gaps.len() as f64
}

#[test]
fn leader_action_targets_are_the_disturbed_experts_commands() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("training_samples_disturbed");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let station = small_station();
    let arm = &station.arms[0];
    let leader = ScriptedLeader::new(Task::StackBlocks, arm.gripper)
        .with_disturbance(Disturbance::new(0.03, 0.5, 11).unwrap());
    let path = record_leader_episode(&dir, 4.0, leader);
    let steps: Vec<Step> = EpisodeReader::open(&path)
        .unwrap()
        .steps()
        .collect::<Result<_, _>>()
        .unwrap();
    let front = front_steps(&steps);
    let opts = SampleOptions {
        actions: ActionSource::Leader,
        ..options(TrackSource::None)
    };
    let samples = episode_samples(&path, &opts).unwrap();
    assert_eq!(samples.len(), front.len().div_ceil(FRAME_STRIDE));
    let last = steps.len() - 1;
    for sample in &samples {
        let i = front[sample.origin.frame];
        // Proprioception stays the follower's.
        let proprio = &sample.observation.proprio[0];
        let measured = tool_position(&steps[i].arms[0].follower.position);
        assert!((proprio.ee_pose_base.translation.vector - measured).norm() < 1e-12);
        // Chunk step k is the leader's command at step i + k - 1, through the teleop mapping.
        for k in 1..=ACTION_HORIZON {
            let leader = steps[(i + k - 1).min(last)].arms[0]
                .leader
                .as_ref()
                .unwrap();
            let q = leader_to_follower(&leader.position, &arm.gripper);
            let q6: [f64; 6] = std::array::from_fn(|j| q[j]);
            let pose = arm.t_base_arm * arm.follower.ee_pose(&q6);
            let got = &sample.action.poses[0][k - 1];
            assert!(
                (got.translation.vector - pose.translation.vector).norm() < 1e-12
                    && got.rotation.angle_to(&pose.rotation) < 1e-9,
                "frame {} step {k}",
                sample.origin.frame
            );
            assert_eq!(sample.action.joints[0][k - 1], q);
            let open = arm.gripper.follower_normalize(q[6]).clamp(0.0, 1.0);
            assert_eq!(
                sample.action.gripper_open[0][k - 1],
                if open >= 0.5 { 1.0 } else { 0.0 }
            );
        }
    }
    // The disturbance pushes the follower off the expert's path: its gap to the leader is
    // well above the tracking lag of the undisturbed expert.
    let (disturbed, clean) = (mean_leader_gap(&steps), mean_leader_gap(&recorded().steps));
    eprintln!(
        "mean leader-follower tool gap: {:.1} mm disturbed (0.03 rad), {:.1} mm clean",
        disturbed * 1e3,
        clean * 1e3
    );
    assert!(
        disturbed > 2.0 * clean && disturbed > 0.005,
        "mean leader-follower gap {:.1} mm disturbed, {:.1} mm clean",
        disturbed * 1e3,
        clean * 1e3
    );
}

#[test]
fn an_empty_session_or_a_missing_view_is_named() {
    let empty = tempfile::tempdir().unwrap();
    let e = session_episodes(&[empty.path().to_path_buf()])
        .unwrap_err()
        .to_string();
    assert!(e.contains(&empty.path().display().to_string()), "{e}");

    let ep = episode();
    let session = ep.parent().unwrap().to_path_buf();
    assert_eq!(session_episodes(&[session]).unwrap(), [ep.to_path_buf()]);
    assert_eq!(
        session_episodes(&[ep.to_path_buf()]).unwrap(),
        [ep.to_path_buf()]
    );

    let mut opts = options(TrackSource::None);
    opts.views = vec!["front".into(), "top".into()];
    let e = episode_samples(ep, &opts).unwrap_err().to_string();
    assert!(
        e.contains(&ep.display().to_string()) && e.contains("`top`") && e.contains("front, back"),
        "{e}"
    );
}

#[test]
fn episodes_load_in_order_and_the_failing_file_is_named() {
    let ep = episode().to_path_buf();
    let mut opts = options(TrackSource::None);
    opts.frame_stride = 20;
    let one = episode_samples(&ep, &opts).unwrap();
    assert!(one.iter().all(|s| s.tracks.is_none()));
    let all = load_samples(&[ep.clone(), ep.clone()], &opts, 2).unwrap();
    assert_eq!(all.len(), 2 * one.len());
    let frames: Vec<usize> = all.iter().map(|s| s.origin.frame).collect();
    let once: Vec<usize> = one.iter().map(|s| s.origin.frame).collect();
    assert_eq!(frames, [once.clone(), once].concat());

    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("episode_000001.mcap");
    std::fs::write(&bad, b"not an episode").unwrap();
    let e = load_samples(&[ep.clone(), bad.clone()], &opts, 2)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&bad.display().to_string()), "{e}");
}
