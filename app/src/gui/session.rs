//! The station behind the Collect screen: the recorder `geomvla record` builds
//! ([`crate::recording::recorder`]) on its own threads, started as a preview as soon as the
//! station is chosen (the station runs, nothing is recorded, no session directory exists) and
//! turned into the session by [`CollectSession::begin`] on the same open devices. The screen's
//! buttons and keys are one more lifecycle event source; the sink's live tap feeds the plots,
//! camera panels and 3D view in every phase.

use crate::jobs::Job;
use crate::recording::{LeaderKind, SessionOptions, record_options, recorder};
use crossbeam_channel::{Receiver, Sender, unbounded};
use geomvla_recorder::devices::leader::keyboard::{KeyAction, map_key};
use geomvla_recorder::episode::{LiveFeed, live_tap};
use geomvla_recorder::lifecycle::{EventSource, LifecycleEvent};
use geomvla_recorder::record::{RecordOptions, RecorderStatus, SessionReport};

/// Lifecycle events from the GUI.
struct GuiEvents(Receiver<LifecycleEvent>);

impl EventSource for GuiEvents {
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        self.0.try_iter().collect()
    }
}

/// Control ticks the live feed holds between two polls: ten seconds at 50 Hz.
const LIVE_TICKS: usize = 512;
/// Camera frames the live feed holds between two polls, per camera.
const LIVE_FRAMES_PER_CAMERA: usize = 2;

/// A running station: previewing, or recording a session.
pub struct CollectSession {
    events: Sender<LifecycleEvent>,
    /// Key presses for the keyboard leader (`None` with other leaders).
    keys: Option<Sender<u8>>,
    /// The preview's way into a session; `None` once begun or after the preview was ended.
    begin: Option<Sender<RecordOptions>>,
    begun: bool,
    /// Recorder progress.
    pub status: Receiver<RecorderStatus>,
    /// Every tick and camera frame, in every phase.
    pub live: LiveFeed,
    /// The run's end (a preview ended without a session reports no episodes).
    pub done: Job<Result<SessionReport, String>>,
}

impl CollectSession {
    /// Opens the station, leader and cameras of `args` (a station of `cameras` cameras) and
    /// previews them: teleop on, cameras streaming, nothing recorded until [`Self::begin`].
    pub fn preview(args: &SessionOptions, cameras: usize) -> anyhow::Result<Self> {
        let (status_tx, status) = unbounded();
        let (keys_tx, keys_rx) = unbounded();
        let keyboard = args.leader == LeaderKind::Keyboard;
        let (rec, _) = recorder(args, status_tx, keyboard.then_some(keys_rx))?;
        let (events, events_rx) = unbounded();
        let (begin, begin_rx) = unbounded();
        let rec = rec
            .add_events(Box::new(GuiEvents(events_rx)))
            .with_preview(begin_rx);
        let (tap, live) = live_tap(LIVE_TICKS, LIVE_FRAMES_PER_CAMERA * cameras.max(1));
        rec.sink().set_live_tap(tap);
        let done = Job::spawn("recording", move |_| {
            rec.run().map_err(|e| format!("{e:#}"))
        });
        Ok(Self {
            events,
            keys: keyboard.then_some(keys_tx),
            begin: Some(begin),
            begun: false,
            status,
            live,
            done,
        })
    }

    /// Starts recording the session `args` describes (directory, episodes, instruction, times)
    /// on the previewed station.
    pub fn begin(&mut self, args: &SessionOptions) -> anyhow::Result<()> {
        let options = record_options(args)?;
        let tx = self
            .begin
            .take()
            .ok_or_else(|| anyhow::anyhow!("the station preview has ended"))?;
        tx.send(options)
            .map_err(|_| anyhow::anyhow!("the station preview has ended"))?;
        self.begun = true;
        Ok(())
    }

    /// Whether a session was begun (else this is a preview).
    pub fn begun(&self) -> bool {
        self.begun
    }

    /// Ends a preview (its devices close; [`Self::done`] then reports no episodes). Nothing
    /// once a session was begun.
    pub fn end_preview(&mut self) {
        self.begin = None;
    }

    /// Sends a lifecycle event (a button).
    pub fn send(&self, event: LifecycleEvent) {
        let _ = self.events.send(event);
    }

    /// A key typed in the GUI, mapped as in `geomvla record`: the keyboard leader gets every
    /// key (motion and lifecycle); with other leaders the lifecycle keys become events.
    pub fn key(&self, byte: u8) {
        match &self.keys {
            Some(k) => {
                let _ = k.send(byte);
            }
            None => {
                if let Some(KeyAction::Lifecycle(e)) = map_key(byte) {
                    self.send(e);
                }
            }
        }
    }
}
