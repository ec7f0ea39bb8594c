//! The Collect session as a frame source for the Debug screen: its latest follower pose and
//! camera frames, lifted into a cloud, as one ever-changing frame.

use crate::frames::FrameSource;
use geomvla_viewer::debug_frame::DebugFrame;
use std::sync::{Arc, Mutex};

/// The latest live frame, written by the Collect screen.
pub type LiveSlot = Arc<Mutex<Option<DebugFrame>>>;

/// Reads the live slot.
pub struct LiveSource(pub LiveSlot);

impl FrameSource for LiveSource {
    fn describe(&self) -> String {
        "live: the Collect session".into()
    }

    fn len(&self) -> usize {
        1
    }

    fn frame(&mut self, _index: usize) -> Result<DebugFrame, String> {
        self.0
            .lock()
            .map_err(|_| "the live frame's lock is poisoned".to_string())?
            .clone()
            .ok_or_else(|| "waiting for a live frame (they arrive while an episode records)".into())
    }
}
