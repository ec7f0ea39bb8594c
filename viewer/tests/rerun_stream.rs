//! The Rerun stream of a replay, decoded from the in-memory sink: entity layout, timelines,
//! trajectory strips, cloud sizes, robot transforms against forward kinematics, the bounded
//! queue under a stalled consumer, and determinism.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod fixture;

use std::collections::{BTreeSet, HashMap};
use std::time::Duration;

use fixture::*;
use geomvla_viewer::debug_frame::{DebugFrame, PolicyFrame};
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::rerun_log::{
    FrameLogOptions, FrameLogger, IMAGE_PLANE_DISTANCE_M, Logger, SinkSpec, blueprint, open_sink,
    paths,
};
use geomvla_viewer::runtime::replay::{ReplayOptions, ReplaySummary, replay};
use geomvla_viewer::runtime::runner::PolicyRunner;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rerun::log::Chunk;

const STRIDE: usize = 3;

/// Replays `source` into a memory sink; returns the chunks and the summary.
fn replay_to_memory(
    source: &EpisodeSource,
    policy: &PolicyRunner,
    seed: u64,
) -> (Vec<Chunk>, ReplaySummary) {
    let meta = source.meta();
    let cams: Vec<String> = meta.cameras.iter().map(|c| c.name.clone()).collect();
    let opened = open_sink(&SinkSpec::Memory, "test", blueprint(&cams, &meta.arms)).unwrap();
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), 4);
    let options = ReplayOptions {
        every: 1,
        query_every: Some(10),
        speed: None,
        seed,
        cloud_stride: STRIDE,
    };
    let summary = replay(source, Some(policy), Some(&logger), &options, |_, _| {}).unwrap();
    let stats = logger.finish().unwrap();
    assert_eq!(stats.dropped, 0, "an offline replay waits for the logger");
    assert_eq!(stats.logged as usize, summary.frames);
    (chunks(&opened.memory.unwrap().take()), summary)
}

fn frame_of(c: &Chunk) -> Vec<i64> {
    c.iter_timepoints()
        .map(|tp| {
            tp.iter()
                .find(|(name, _)| name.as_str() == paths::FRAME_TIMELINE)
                .map(|(_, cell)| cell.as_i64())
                .expect("row on the frame timeline")
        })
        .collect()
}

fn of_entity<'a>(chunks: &'a [Chunk], entity: &str) -> Vec<&'a Chunk> {
    chunks
        .iter()
        .filter(|c| c.entity_path().to_string().trim_start_matches('/') == entity)
        .collect()
}

#[test]
fn replay_stream_has_the_layout_counts_and_robot_fk() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.6);
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let source = EpisodeSource::open(&episode).unwrap();
    assert_eq!(source.len(), 30);
    // The station comes back from the episode's attachments.
    let original = small_station();
    let station = source.station();
    assert_eq!(station.cameras.len(), original.cameras.len());
    for (a, b) in station.cameras.iter().zip(&original.cameras) {
        assert_eq!((&a.name, a.intrinsics), (&b.name, b.intrinsics));
    }
    assert_eq!(
        station.arms[0].follower.links.len(),
        original.arms[0].follower.links.len()
    );
    let (chunks, summary) = replay_to_memory(&source, &policy, 11);
    assert_eq!(summary.frames, 30);
    assert_eq!(summary.queries.len(), 3);
    assert!(summary.queries[0].error.is_some());

    let entities: BTreeSet<String> = chunks
        .iter()
        .map(|c| {
            c.entity_path()
                .to_string()
                .trim_start_matches('/')
                .to_string()
        })
        .collect();
    let mut expected = vec![
        paths::POINTS.to_string(),
        paths::TOKENS.into(),
        paths::ANCHORS.into(),
        paths::TRAJECTORIES.into(),
        paths::TRAJECTORY_POINTS.into(),
        paths::predicted_path("right"),
        paths::recorded_path("right"),
        paths::joint_scalar("right", "waist"),
        paths::timing_scalar("total"),
        paths::error_scalar("translation_mm"),
        paths::LOG.into(),
    ];
    for cam in ["front", "back", "wrist"] {
        expected.push(paths::camera(cam));
        expected.push(paths::camera_image(cam));
        expected.push(paths::camera_depth(cam));
    }
    let arm_model = &source.station().arms[0].follower;
    for l in &arm_model.links {
        expected.push(paths::link("right", &l.name));
    }
    for e in &expected {
        assert!(entities.contains(e), "no entity {e}; have {entities:?}");
    }
    // Every camera's image plane and frustum are drawn IMAGE_PLANE_DISTANCE_M deep (Rerun's
    // default stretched the 3D view's bounds past the table).
    let plane_id = rerun::Pinhole::descriptor_image_plane_distance().component;
    for cam in ["front", "back", "wrist"] {
        let mut planes = 0;
        for c in of_entity(&chunks, &paths::camera(cam)) {
            for d in c.iter_component::<rerun::components::ImagePlaneDistance>(plane_id) {
                assert_eq!(d[0].0.0, IMAGE_PLANE_DISTANCE_M, "{cam}");
                planes += 1;
            }
        }
        assert!(planes > 0, "{cam}: no pinhole with an image plane distance");
    }
    // Every temporal chunk is on both timelines.
    for c in chunks.iter().filter(|c| !c.is_static()) {
        let t: BTreeSet<String> = c.timelines().keys().map(|k| k.to_string()).collect();
        assert!(
            t.contains(paths::FRAME_TIMELINE) && t.contains(paths::TIME_TIMELINE),
            "{} is on {t:?}",
            c.entity_path()
        );
    }

    // One trajectory row per query: a strip of H + 1 points per anchor with valid depth (the
    // others have no trajectory).
    let cfg = &policy.checkpoint().config.trajectory;
    let strips_id = rerun::LineStrips3D::descriptor_strips().component;
    let mut rows = 0;
    for c in of_entity(&chunks, paths::TRAJECTORIES) {
        for strips in c.iter_component::<rerun::LineStrip3D>(strips_id) {
            rows += 1;
            assert!(!strips.is_empty() && strips.len() <= cfg.num_anchors());
            assert!(strips.iter().all(|s| s.0.len() == cfg.horizon + 1));
        }
    }
    assert_eq!(rows, 3);

    // The cloud logged at each frame has as many points as that step lifts.
    let pos_id = rerun::Points3D::descriptor_positions().component;
    let mut checked = 0;
    for c in of_entity(&chunks, paths::POINTS) {
        for (f, pts) in frame_of(c)
            .into_iter()
            .zip(c.iter_component::<rerun::Position3D>(pos_id))
        {
            let frame = source.frame(f as usize, STRIDE, 0).unwrap();
            assert!(frame.cloud.len() > 1000);
            assert_eq!(pts.len(), frame.cloud.len(), "frame {f}");
            checked += 1;
        }
    }
    assert_eq!(checked, 30);

    // Link transforms are the FK of the logged joint scalars.
    let scalar_id = rerun::Scalars::descriptor_scalars().component;
    let mut joints: HashMap<i64, [f64; 7]> = HashMap::new();
    for (j, name) in geomvla_recorder::station::arm::JOINT_NAMES
        .iter()
        .enumerate()
    {
        for c in of_entity(&chunks, &paths::joint_scalar("right", name)) {
            for (f, v) in frame_of(c)
                .into_iter()
                .zip(c.iter_component::<rerun::components::Scalar>(scalar_id))
            {
                joints.entry(f).or_default()[j] = v[0].0.0;
            }
        }
    }
    assert_eq!(joints.len(), 30);
    let arm = &source.station().arms[0];
    let t_id = rerun::Transform3D::descriptor_translation().component;
    let q_id = rerun::Transform3D::descriptor_quaternion().component;
    let mut compared = 0;
    for (li, link) in arm_model.links.iter().enumerate() {
        for c in of_entity(&chunks, &paths::link("right", &link.name)) {
            let frames = frame_of(c);
            let ts = c.iter_component::<rerun::components::Translation3D>(t_id);
            let qs = c.iter_component::<rerun::components::RotationQuat>(q_id);
            for ((f, t), q) in frames.into_iter().zip(ts).zip(qs) {
                let js = joints[&f];
                let q6: [f64; 6] = std::array::from_fn(|i| js[i]);
                let fk = arm
                    .follower
                    .link_poses(&q6, arm.gripper.follower_to_finger(js[6]))[li];
                let t = t[0].0;
                let logged_t = Vector3::new(t.x() as f64, t.y() as f64, t.z() as f64);
                assert!(
                    (logged_t - fk.translation.vector).norm() < 1e-5,
                    "{}",
                    link.name
                );
                let [x, y, z, w] = q[0].0.0;
                let logged_q = UnitQuaternion::from_quaternion(Quaternion::new(
                    w as f64, x as f64, y as f64, z as f64,
                ));
                assert!(logged_q.angle_to(&fk.rotation) < 1e-5, "{}", link.name);
                compared += 1;
            }
        }
    }
    assert_eq!(compared, 30 * arm_model.links.len());
}

#[test]
fn a_paper_sized_prediction_logs_400_strips_of_16_points() {
    let opened = open_sink(&SinkSpec::Memory, "paper", blueprint(&[], &[])).unwrap();
    let anchors: Vec<[f32; 3]> = (0..400)
        .map(|i| [(i % 20) as f32 * 0.02, (i / 20) as f32 * 0.02, 0.0])
        .collect();
    let trajectories = anchors
        .iter()
        .map(|a| (0..16).map(|k| [a[0], a[1], k as f32 * 0.01]).collect())
        .collect();
    let frame = DebugFrame {
        prediction: Some(PolicyFrame {
            anchor_valid: vec![true; 400],
            anchors,
            trajectories,
            ..PolicyFrame::default()
        }),
        ..DebugFrame::default()
    };
    FrameLogger::new(FrameLogOptions::default())
        .log(&opened.rec, &frame)
        .unwrap();
    opened.rec.flush_blocking().unwrap();
    let chunks = chunks(&opened.memory.unwrap().take());
    let strips_id = rerun::LineStrips3D::descriptor_strips().component;
    let strips: Vec<_> = of_entity(&chunks, paths::TRAJECTORIES)
        .into_iter()
        .flat_map(|c| {
            c.iter_component::<rerun::LineStrip3D>(strips_id)
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(strips.len(), 1);
    assert_eq!(strips[0].len(), 400);
    assert!(strips[0].iter().all(|s| s.0.len() == 16));
    let pos_id = rerun::Points3D::descriptor_positions().component;
    let n: usize = of_entity(&chunks, paths::TRAJECTORY_POINTS)
        .into_iter()
        .flat_map(|c| {
            c.iter_component::<rerun::Position3D>(pos_id)
                .map(|p| p.len())
                .collect::<Vec<_>>()
        })
        .sum();
    assert_eq!(n, 400 * 15, "every future point, coloured by its step");
}

#[test]
fn a_stalled_logger_drops_and_counts_instead_of_blocking() {
    let opened = open_sink(&SinkSpec::Memory, "stall", blueprint(&[], &[])).unwrap();
    let (gate_tx, gate_rx) = crossbeam_channel::bounded::<()>(0);
    // The consumer stalls on every frame until the test opens the gate.
    let logger = Logger::start_with(opened.rec, 2, move |_, _| {
        let _ = gate_rx.recv();
        Ok(())
    });
    let (done_tx, done_rx) = crossbeam_channel::bounded(1);
    let submitter = std::thread::spawn(move || {
        let accepted = (0..50)
            .filter(|&i| {
                logger.submit(DebugFrame {
                    frame: i,
                    ..DebugFrame::default()
                })
            })
            .count();
        done_tx.send(()).unwrap();
        (logger, accepted)
    });
    done_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("submit blocked behind a stalled consumer");
    let (logger, accepted) = submitter.join().unwrap();
    // At most the queue (2) plus the frame in the consumer's hands got through.
    assert!(accepted <= 3, "{accepted} accepted");
    let stats = logger.stats();
    assert_eq!(stats.submitted, 50);
    assert_eq!(stats.dropped as usize, 50 - accepted);
    // Release the consumer: everything accepted is logged, nothing else.
    std::thread::spawn(move || while gate_tx.send(()).is_ok() {});
    let stats = logger.finish().unwrap();
    assert_eq!(stats.logged as usize, accepted);
    assert_eq!(stats.logged + stats.dropped, 50);
}

#[test]
fn a_replay_logs_the_same_data_twice() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.3);
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let source = EpisodeSource::open(&episode).unwrap();
    let (a, _) = replay_to_memory(&source, &policy, 5);
    let (b, _) = replay_to_memory(&source, &policy, 5);
    let (ra, rb) = (rows(&a), rows(&b));
    assert!(ra.len() > 100);
    // Timings differ from run to run; everything else must not.
    let strip = |r: &Vec<Row>| -> Vec<Row> {
        r.iter()
            .filter(|r| !r.entity.starts_with("plots/timings"))
            .cloned()
            .collect()
    };
    let (sa, sb) = (strip(&ra), strip(&rb));
    assert_eq!(sa.len(), sb.len());
    for (x, y) in sa.iter().zip(&sb) {
        assert!(x == y, "{} at {:?} differs", x.entity, x.times);
    }
    let (c, _) = replay_to_memory(&source, &policy, 6);
    assert_ne!(
        strip(&rows(&c)),
        strip(&ra),
        "the seed changes the predictions"
    );
}

#[test]
fn a_saved_rrd_decodes_to_the_same_rows_as_memory() {
    let dir = tempfile::tempdir().unwrap();
    let episode = record_episode(dir.path(), 0.2);
    let policy = PolicyRunner::load(tiny_checkpoint(dir.path())).unwrap();
    let source = EpisodeSource::open(&episode).unwrap();
    let (memory, _) = replay_to_memory(&source, &policy, 2);

    let rrd = dir.path().join("out/replay.rrd");
    let opened = open_sink(&SinkSpec::Save(rrd.clone()), "test", blueprint(&[], &[])).unwrap();
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), 4);
    let options = ReplayOptions {
        every: 1,
        query_every: Some(10),
        speed: None,
        seed: 2,
        cloud_stride: STRIDE,
    };
    replay(&source, Some(&policy), Some(&logger), &options, |_, _| {}).unwrap();
    logger.finish().unwrap();
    drop(opened.memory);
    let file = std::io::BufReader::new(std::fs::File::open(&rrd).unwrap());
    let msgs: Vec<rerun::log::LogMsg> =
        rerun::external::re_log_encoding::DecoderApp::decode_eager(file)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
    let not_timing = |r: &Row| !r.entity.starts_with("plots/timings");
    let from_file: Vec<Row> = rows(&chunks(&msgs))
        .into_iter()
        .filter(not_timing)
        .collect();
    let from_memory: Vec<Row> = rows(&memory).into_iter().filter(not_timing).collect();
    assert_eq!(from_file.len(), from_memory.len());
    assert!(
        from_file == from_memory,
        "the .rrd differs from the memory stream"
    );
}
