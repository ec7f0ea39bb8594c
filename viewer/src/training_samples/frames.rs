//! The distinct frames of one camera in an episode and the control step each first appears at
//! (steps share a camera frame through its `Arc` until the next one arrives).

use std::sync::Arc;

use geomvla_recorder::episode::{DecodedFrame, Step};

/// One distinct frame of a camera.
#[derive(Clone, Debug)]
pub(super) struct CameraFrameAt {
    /// The first step that shows it.
    pub step: usize,
    /// The frame (body ids included where recorded).
    pub frame: Arc<DecodedFrame>,
}

impl CameraFrameAt {
    /// The frame's capture time, nanoseconds.
    pub fn stamp_ns(&self) -> u64 {
        self.frame.frame.stamp_ns
    }
}

/// The distinct frames of `camera` over `steps`, in order; a new frame is one whose stamp
/// differs from the previous one's. Steps without a frame of the camera are skipped.
pub(super) fn camera_frames<'a>(
    steps: impl IntoIterator<Item = &'a Step>,
    camera: &str,
) -> Vec<CameraFrameAt> {
    let mut out: Vec<CameraFrameAt> = Vec::new();
    for (i, step) in steps.into_iter().enumerate() {
        let Some(f) = step.frames.iter().find(|f| f.frame.camera == camera) else {
            continue;
        };
        if out
            .last()
            .is_none_or(|last| last.stamp_ns() != f.frame.stamp_ns)
        {
            out.push(CameraFrameAt {
                step: i,
                frame: f.clone(),
            });
        }
    }
    out
}
