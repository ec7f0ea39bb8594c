//! An RGB-D camera's frames dropped for want of a partner stream are counted into the health
//! of the episode they fell in: only those between its first and last frame, not the ones
//! dropped before the episode opened.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use geomvla_recorder::devices::cameras::{Camera, CameraError, spawn};
use geomvla_recorder::episode::RecordingSink;
use geomvla_recorder::episode::{
    CameraSpec, EpisodeMeta, EpisodeReader, EpisodeStatus, EpisodeWriter, WriterOptions,
};
use geomvla_recorder::station::frame::RgbdFrame;
use geomvla_recorder::station::pinhole::CameraIntrinsics;

/// Frames at the given stamps, each with the running unpaired count it reports after it.
struct Paired {
    frames: std::vec::IntoIter<(u64, u64)>,
    unpaired: u64,
}

fn spec() -> CameraSpec {
    CameraSpec {
        name: "cam_high".into(),
        intrinsics: CameraIntrinsics::centred(2, 2, 2.0, 0.1, 2.0),
        body_id: false,
    }
}

impl Camera for Paired {
    fn name(&self) -> &str {
        "cam_high"
    }

    fn spec(&self) -> CameraSpec {
        spec()
    }

    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        Ok(self.frames.next().map(|(stamp_ns, unpaired)| {
            self.unpaired = unpaired;
            RgbdFrame {
                camera: "cam_high".into(),
                stamp_ns,
                width: 2,
                height: 2,
                color: vec![128; 12],
                depth_mm: vec![500; 4],
                body_id: Vec::new(),
            }
        }))
    }

    fn unpaired(&self) -> u64 {
        self.unpaired
    }
}

#[test]
fn unpaired_frames_are_counted_into_the_episode_they_fell_in() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000000.mcap");
    let meta = EpisodeMeta {
        episode: 0,
        task: "stack_blocks".into(),
        instruction: "stack".into(),
        robot: "aloha2".into(),
        station: "test".into(),
        arms: vec!["right".into()],
        cameras: vec![spec()],
        control_hz: 50.0,
        camera_fps: 30.0,
        status: EpisodeStatus::Recording,
        success: None,
        health: None,
    };
    let writer = EpisodeWriter::create(&path, meta, &[], WriterOptions::default()).unwrap();
    let sink = Arc::new(RecordingSink::default());
    // The episode starts at 1 s: the two frames dropped before it are not its own.
    sink.open(writer, 1_000_000_000);
    let ms = 1_000_000;
    let frames = vec![
        (0, 1),
        (500 * ms, 2),
        (1000 * ms, 2),
        (1033 * ms, 3),
        (1066 * ms, 5),
        (1100 * ms, 5),
    ];
    let camera = Paired {
        frames: frames.into_iter(),
        unpaired: 0,
    };
    let stats = spawn(
        Box::new(camera),
        sink.clone(),
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap()
    .join()
    .unwrap();
    assert_eq!((stats.captured, stats.recorded, stats.unpaired), (6, 4, 5));
    let summary = sink.take().unwrap().finish(true, None).unwrap();
    let health = summary.meta.health.unwrap();
    assert_eq!(health.camera_unpaired.get("cam_high"), Some(&3));
    let reader = EpisodeReader::open(&path).unwrap();
    let read = reader.meta().health.as_ref().unwrap();
    assert_eq!(read.camera_unpaired, health.camera_unpaired);
}
