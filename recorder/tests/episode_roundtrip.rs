//! Write → read round trip of a synthetic 640×480 RGB-D episode through an MCAP file.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

mod episode_fixture;

use std::collections::BTreeSet;

use episode_fixture::*;
use geomvla_recorder::episode::schema::{foxglove, geomvla};
use geomvla_recorder::episode::{
    BodyPose, EpisodeAttachment, EpisodeReader, EpisodeStatus, EpisodeWriter, Transform,
    WriterOptions, camera_frame_id, topics,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use prost::Message;

const W: u32 = 640;
const H: u32 = 480;
const TICKS: u64 = 50;
const FRAMES: u64 = 30;

fn attachments() -> Vec<EpisodeAttachment> {
    vec![
        EpisodeAttachment {
            name: "vx300s.urdf".into(),
            media_type: "application/xml".into(),
            data: b"<robot name=\"vx300s\"><link name=\"base_link\"/></robot>".to_vec(),
        },
        EpisodeAttachment {
            name: "station.toml".into(),
            media_type: "application/toml".into(),
            data: b"name = \"aloha2_default\"\n".to_vec(),
        },
    ]
}

fn t_world_cam(c: usize) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.1 * c as f64, -0.2, 0.8),
        UnitQuaternion::from_euler_angles(-2.0, 0.1 * c as f64, 0.3),
    )
}

/// Writes one second of a two-arm, three-camera episode; returns the file.
fn write_episode(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("episode_000007.mcap");
    let mut w = EpisodeWriter::create(
        &path,
        meta(7, &CAMERAS, W, H, true),
        &attachments(),
        WriterOptions {
            // Large enough that nothing is dropped on a loaded test machine.
            queue_capacity: 1024,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let transforms: Vec<Transform> = (0..CAMERAS.len())
        .map(|c| Transform {
            parent: "world".into(),
            child: camera_frame_id(CAMERAS[c]),
            t_parent_child: t_world_cam(c),
        })
        .collect();
    assert!(w.record_transforms(T0, transforms).unwrap());
    let (mut k, mut j) = (0, 0);
    while k < TICKS || j < FRAMES {
        // Interleave by time as a live recorder would.
        if j >= FRAMES || (k < TICKS && T0 + k * TICK_NS <= frame_stamp(j)) {
            assert!(w.record_tick(tick(k)).unwrap(), "tick {k} dropped");
            if k % 10 == 0 {
                let bodies = vec![BodyPose {
                    id: 3,
                    name: "red_cube".into(),
                    t_frame_body: Isometry3::translation(0.01 * k as f64, 0.0, 0.02),
                }];
                assert!(
                    w.record_body_poses(T0 + k * TICK_NS, "world", bodies)
                        .unwrap()
                );
            }
            k += 1;
        } else {
            for (c, cam) in CAMERAS.iter().enumerate() {
                assert!(w.record_frame(frame(cam, c, j, W, H, true)).unwrap());
            }
            j += 1;
        }
    }
    let summary = w.finish(true, None).unwrap();
    assert_eq!(summary.meta.success, Some(true));
    assert_eq!(w_dropped(&summary), 0);
    path
}

fn w_dropped(s: &geomvla_recorder::episode::EpisodeSummary) -> u64 {
    s.meta.health.as_ref().unwrap().dropped_frames
}

#[test]
fn episode_round_trip_is_exact_except_jpeg() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_episode(dir.path());
    let r = EpisodeReader::open(&path).unwrap();
    assert!(r.is_complete());

    // Metadata and attachments.
    let m = r.meta();
    assert_eq!(m.status, EpisodeStatus::Finished);
    assert_eq!(m.success, Some(true));
    assert_eq!(m.episode, 7);
    assert_eq!(m.task, "transfer_cube");
    assert_eq!(
        m.instruction,
        "pick up the red cube and hand it to the other arm"
    );
    assert_eq!(m.cameras, meta(7, &CAMERAS, W, H, true).cameras);
    let health = m.health.as_ref().unwrap();
    assert_eq!(health.dropped_frames, 0);
    assert!((health.control_hz - 50.0).abs() < 1e-6, "{health:?}");
    assert!(
        (health.camera_fps["cam_high"] - 30.0).abs() < 1e-3,
        "{health:?}"
    );
    assert!(health.healthy);
    assert_eq!(r.attachments(), attachments().as_slice());

    // Channels, schema names and counts.
    let expect = |topic: &str, schema: &str, count: u64| {
        let c = r
            .channel(topic)
            .unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(c.schema_name, schema, "{topic}");
        assert_eq!(c.schema_encoding, "protobuf");
        assert_eq!(c.message_encoding, "protobuf");
        assert_eq!(c.message_count, count, "{topic}");
    };
    for cam in CAMERAS {
        expect(&topics::color(cam), "foxglove.CompressedImage", FRAMES);
        expect(&topics::depth(cam), "foxglove.RawImage", FRAMES);
        expect(&topics::body_id(cam), "foxglove.RawImage", FRAMES);
        expect(
            &topics::calibration(cam),
            "foxglove.CameraCalibration",
            FRAMES,
        );
    }
    for arm in ARMS {
        expect(&topics::follower(arm), "foxglove.JointStates", TICKS);
        expect(&topics::leader(arm), "foxglove.JointStates", TICKS);
        expect(&topics::ee_pose(arm), "foxglove.PoseInFrame", TICKS);
    }
    expect(topics::TF, "foxglove.FrameTransforms", 1);
    expect(topics::ACTION, "geomvla.Action", TICKS);
    expect(topics::BODY_POSES, "geomvla.BodyPoses", TICKS / 10);
    let rate = r.channel(&topics::follower("left")).unwrap().rate_hz();
    assert!((rate - 50.0).abs() < 1e-6, "{rate}");

    // Messages come in time order; seeking skips exactly the earlier ones.
    let all: Vec<_> = r.messages().map(Result::unwrap).collect();
    let total: u64 = r.channels().map(|c| c.message_count).sum();
    assert_eq!(all.len() as u64, total);
    assert!(all.windows(2).all(|w| w[0].log_time <= w[1].log_time));
    let t_seek = T0 + 500_000_000;
    let after: Vec<_> = r.messages_from(t_seek).map(Result::unwrap).collect();
    assert_eq!(
        after.len(),
        all.iter().filter(|m| m.log_time >= t_seek).count()
    );
    assert!(after.iter().all(|m| m.log_time >= t_seek));

    // Transforms and body poses decode to what was written.
    let tf = all.iter().find(|m| m.channel.topic == topics::TF).unwrap();
    let tf: foxglove::FrameTransforms = tf.decode(r.path()).unwrap();
    for (c, t) in tf.transforms.iter().enumerate() {
        let back =
            geomvla_recorder::episode::messages::transforms_from_msg(&foxglove::FrameTransforms {
                transforms: vec![t.clone()],
            })
            .unwrap();
        assert_eq!(back[0].child, camera_frame_id(CAMERAS[c]));
        let d = back[0].t_parent_child.inverse() * t_world_cam(c);
        assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-12);
    }
    let bodies = all
        .iter()
        .filter(|m| m.channel.topic == topics::BODY_POSES)
        .map(|m| m.decode::<geomvla::BodyPoses>(r.path()).unwrap())
        .collect::<Vec<_>>();
    assert_eq!(bodies[2].bodies[0].name, "red_cube");
    assert_eq!(
        bodies[2].bodies[0]
            .pose
            .as_ref()
            .unwrap()
            .position
            .as_ref()
            .unwrap()
            .x,
        0.2
    );

    // Steps: exact joint states, actions and poses; nearest frames; exact depth.
    let steps: Vec<_> = r.steps().map(Result::unwrap).collect();
    assert_eq!(steps.len() as u64, TICKS);
    let mut worst_mean_err = 0.0f64;
    let mut seen_frames = BTreeSet::new();
    for (k, step) in steps.iter().enumerate() {
        let want = tick(k as u64);
        assert_eq!(step.stamp_ns, want.stamp_ns);
        assert_eq!(step.arms.len(), 2);
        for (a, arm) in step.arms.iter().enumerate() {
            let w = &want.arms[a];
            assert_eq!(arm.arm, ARMS[a]);
            assert_eq!(arm.follower, w.follower, "tick {k} arm {a}");
            assert_eq!(arm.leader, w.leader);
            assert_eq!(arm.action, w.action);
            let (p, q) = (arm.ee_pose.unwrap(), w.ee_pose.unwrap());
            assert_eq!(p.translation, q.translation);
            assert!(p.rotation.angle_to(&q.rotation) < 1e-12);
        }
        assert_eq!(step.frames.len(), CAMERAS.len());
        assert_eq!(step.transforms.len(), CAMERAS.len());
        for (c, cam) in CAMERAS.iter().enumerate() {
            let t = step.transform(&camera_frame_id(cam)).unwrap();
            assert_eq!(t.parent, "world");
            let d = t.t_parent_child.inverse() * t_world_cam(c);
            assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-12);
        }
        // Independently computed nearest frame index.
        let t = step.stamp_ns as i128;
        let j = (0..FRAMES)
            .min_by_key(|&j| ((frame_stamp(j) as i128 - t).abs(), j))
            .unwrap();
        for (c, f) in step.frames.iter().enumerate() {
            assert_eq!(f.frame.camera, CAMERAS[c]);
            assert_eq!(f.frame.stamp_ns, frame_stamp(j), "tick {k} camera {c}");
            assert_eq!(f.intrinsics, intrinsics(W, H));
            if seen_frames.insert((c, j)) {
                let orig = frame(CAMERAS[c], c, j, W, H, true);
                assert_eq!(f.frame.depth_mm, orig.depth_mm, "depth must be exact");
                assert_eq!(f.frame.body_id, orig.body_id, "body ids must be exact");
                assert_eq!((f.frame.width, f.frame.height), (W, H));
                let err: u64 = f
                    .frame
                    .color
                    .iter()
                    .zip(&orig.color)
                    .map(|(&a, &b)| (a as i64 - b as i64).unsigned_abs())
                    .sum();
                worst_mean_err = worst_mean_err.max(err as f64 / orig.color.len() as f64);
            }
        }
    }
    eprintln!("JPEG worst mean abs error {worst_mean_err:.3}");
    // JPEG at quality 90 on these noisy gradients: mean absolute error per channel value.
    assert!(worst_mean_err < 4.0, "JPEG mean abs error {worst_mean_err}");
    assert!(
        worst_mean_err > 0.0,
        "colour went through JPEG, it cannot be bit-exact"
    );

    // Steps from a time start at the first tick at or after it.
    let first = r.steps_from(t_seek).next().unwrap().unwrap();
    assert_eq!(first.stamp_ns, T0 + 25 * TICK_NS);
}

/// A second, independent reader path: the `mcap` crate's own summary and message stream, and
/// the schema data parsed as a protobuf `FileDescriptorSet`.
#[test]
fn mcap_crate_reads_the_episode_and_schemas_are_descriptor_sets() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_episode(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section");
    let stats = summary.stats.as_ref().expect("statistics");
    let ours = EpisodeReader::open(&path).unwrap();
    let ours_total: u64 = ours.channels().map(|c| c.message_count).sum();
    assert_eq!(stats.message_count, ours_total);
    assert!(summary.chunk_indexes.len() >= 2);
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    let count = mcap::MessageStream::new(&bytes).unwrap().count() as u64;
    assert_eq!(count, ours_total);

    let mut names = BTreeSet::new();
    for schema in summary.schemas.values() {
        assert_eq!(schema.encoding, "protobuf");
        let set = prost_types::FileDescriptorSet::decode(schema.data.as_ref()).unwrap();
        let (package, message) = schema.name.rsplit_once('.').unwrap();
        let declared = set
            .file
            .iter()
            .any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == message));
        assert!(
            declared,
            "{} not declared in its descriptor set",
            schema.name
        );
        let files: BTreeSet<&str> = set.file.iter().map(|f| f.name()).collect();
        for f in &set.file {
            for dep in &f.dependency {
                assert!(
                    files.contains(dep.as_str()),
                    "{}: import {dep} missing",
                    schema.name
                );
            }
        }
        names.insert(schema.name.clone());
    }
    let want: BTreeSet<String> = [
        "foxglove.CompressedImage",
        "foxglove.RawImage",
        "foxglove.CameraCalibration",
        "foxglove.FrameTransforms",
        "foxglove.JointStates",
        "foxglove.PoseInFrame",
        "geomvla.Action",
        "geomvla.BodyPoses",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    assert_eq!(names, want);

    // Foxglove field numbers: a JPEG CompressedImage read with the published numbering.
    let color = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .find(|m| m.channel.topic == "/cam_high/color")
        .unwrap();
    let img = foxglove::CompressedImage::decode(color.data.as_ref()).unwrap();
    assert_eq!(img.format, "jpeg");
    assert_eq!(&img.data[..2], &[0xFF, 0xD8], "JPEG SOI marker");
    // Field 4 is frame_id (tag byte 0x22), field 3 is format (0x1a): check the wire bytes.
    assert!(
        color
            .data
            .windows(5)
            .any(|w| w == [0x1a, 0x04, b'j', b'p', b'e'])
    );
}

/// A camera that stops mid-episode does not hold back the steps: later ticks get its last
/// frame, and the other camera keeps its nearest frames.
#[test]
fn steps_continue_after_a_camera_stops() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000008.mcap");
    let (w_px, h_px) = (96, 64);
    let mut w = EpisodeWriter::create(
        &path,
        meta(8, &CAMERAS[..2], w_px, h_px, false),
        &[],
        WriterOptions {
            queue_capacity: 1024,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let ticks = 150; // 3 s
    let frames = 90;
    let (mut k, mut j) = (0, 0);
    while k < ticks || j < frames {
        if j >= frames || (k < ticks && T0 + k * TICK_NS <= frame_stamp(j)) {
            assert!(w.record_tick(tick(k)).unwrap());
            k += 1;
        } else {
            assert!(
                w.record_frame(frame(CAMERAS[0], 0, j, w_px, h_px, false))
                    .unwrap()
            );
            if j < 15 {
                // The second camera dies after half a second.
                assert!(
                    w.record_frame(frame(CAMERAS[1], 1, j, w_px, h_px, false))
                        .unwrap()
                );
            }
            j += 1;
        }
    }
    w.finish(true, None).unwrap();
    let r = EpisodeReader::open(&path).unwrap();
    let steps: Vec<_> = r.steps().map(Result::unwrap).collect();
    assert_eq!(steps.len() as u64, ticks);
    let last = steps.last().unwrap();
    assert_eq!(last.frames[1].frame.stamp_ns, frame_stamp(14));
    let t = last.stamp_ns as i128;
    let j = (0..frames)
        .min_by_key(|&j| ((frame_stamp(j) as i128 - t).abs(), j))
        .unwrap();
    assert_eq!(last.frames[0].frame.stamp_ns, frame_stamp(j));
}
