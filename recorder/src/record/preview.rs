//! The preview before a session: the station runs as it will while recording — the control
//! loop at its rate with teleop on, the cameras capturing, the simulated world shown to its
//! cameras — while nothing is recorded and no session directory exists yet. What it shows
//! reaches a display through the sink's live tap. It ends with the session's options (its
//! recording then starts on the same devices, without reopening them) or when the sender is
//! dropped.

use crossbeam_channel::{Receiver, TryRecvError};

use super::world_log::publish_world;
use super::{RecordError, RecordOptions};
use crate::clock::{TickTiming, Ticker};
use crate::devices::cameras::SnapshotBoard;
use crate::episode::RecordingSink;
use crate::lifecycle::EventSource;
use crate::sim::camera_due;
use crate::teleop::ControlLoop;

/// What the preview runs on (borrowed from the recorder's control thread).
pub(super) struct PreviewRun<'a> {
    pub(super) control: &'a mut ControlLoop,
    pub(super) events: &'a mut [Box<dyn EventSource>],
    pub(super) sink: &'a RecordingSink,
    /// Where the simulated cameras take the world from (`None`: no simulated cameras).
    pub(super) board: Option<&'a SnapshotBoard>,
    pub(super) camera_hz: f64,
    pub(super) control_hz: f64,
    /// Layout seed of the session's first episode (the simulated scene shown).
    pub(super) seed: u64,
}

impl PreviewRun<'_> {
    /// Runs ticks from `timing` on until `begin` brings the session's options or is dropped
    /// (`None`). Lifecycle events (keys, buttons) mean nothing before a session and are
    /// dropped. Its ticks are not part of the session's report.
    pub(super) fn run(
        self,
        ticker: &mut Ticker,
        mut timing: TickTiming,
        begin: &Receiver<RecordOptions>,
    ) -> Result<Option<RecordOptions>, RecordError> {
        self.control.prepare_episode(self.seed);
        loop {
            match begin.try_recv() {
                Ok(options) => return Ok(Some(options)),
                Err(TryRecvError::Disconnected) => return Ok(None),
                Err(TryRecvError::Empty) => {}
            }
            let _ = self.control.leader.poll_events();
            for s in self.events.iter_mut() {
                let _ = s.poll_events();
            }
            let rec = self.control.tick(timing.stamp_ns, false)?;
            self.sink.offer_live_tick(|| rec.to_tick());
            let due = camera_due(timing.index as usize, self.control_hz, self.camera_hz);
            if let (Some(board), Some(world), true) = (self.board, self.control.robot.world(), due)
            {
                publish_world(board, world, timing.stamp_ns, timing.index, 0);
            }
            self.control.advance();
            timing = ticker.wait();
        }
    }
}
