//! The live tap: copies of every control tick and camera frame of a running station, in every
//! phase (preview before a session, countdown, recording, reset), for a live display. It never
//! slows the control loop: an item the reader has no room for is skipped, not waited for.

use crossbeam_channel::{Receiver, Sender, bounded};

use super::Tick;
use crate::station::frame::RgbdFrame;

/// The sending half, given to [`super::RecordingSink::set_live_tap`].
pub struct LiveTap {
    ticks: Sender<Tick>,
    frames: Sender<RgbdFrame>,
}

/// The receiving half: what a display polls.
pub struct LiveFeed {
    /// Control ticks, oldest first (skipped while the channel is full).
    pub ticks: Receiver<Tick>,
    /// Camera frames of every camera, oldest first (skipped while the channel is full).
    pub frames: Receiver<RgbdFrame>,
}

/// A tap with room for `ticks` ticks and `frames` frames between two polls of its feed.
pub fn live_tap(ticks: usize, frames: usize) -> (LiveTap, LiveFeed) {
    let (ticks_tx, ticks_rx) = bounded(ticks.max(1));
    let (frames_tx, frames_rx) = bounded(frames.max(1));
    (
        LiveTap {
            ticks: ticks_tx,
            frames: frames_tx,
        },
        LiveFeed {
            ticks: ticks_rx,
            frames: frames_rx,
        },
    )
}

impl LiveTap {
    /// Sends the tick `make` builds when there is room (it is not built otherwise).
    pub(super) fn offer_tick(&self, make: impl FnOnce() -> Tick) {
        if !self.ticks.is_full() {
            let _ = self.ticks.try_send(make());
        }
    }

    /// Sends a copy of `frame` when there is room (it is not copied otherwise).
    pub(super) fn offer_frame(&self, frame: &RgbdFrame) {
        if !self.frames.is_full() {
            let _ = self.frames.try_send(frame.clone());
        }
    }
}
