//! A recording session running behind the Collect screen: the recorder `geomvla record`
//! builds ([`crate::recording::recorder`]) on its own threads, with the screen's buttons and
//! keys as one more lifecycle event source and taps for live plots and camera panels.

use crate::jobs::Job;
use crate::recording::{LeaderKind, SessionOptions, recorder};
use crossbeam_channel::{Receiver, Sender, unbounded};
use geomvla_recorder::devices::leader::keyboard::{KeyAction, map_key};
use geomvla_recorder::episode::Tick;
use geomvla_recorder::lifecycle::{EventSource, LifecycleEvent};
use geomvla_recorder::record::{RecorderStatus, SessionReport};
use geomvla_recorder::station::frame::RgbdFrame;

/// Lifecycle events from the GUI.
struct GuiEvents(Receiver<LifecycleEvent>);

impl EventSource for GuiEvents {
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        self.0.try_iter().collect()
    }
}

/// A running session.
pub struct CollectSession {
    events: Sender<LifecycleEvent>,
    /// Key presses for the keyboard leader (`None` with other leaders).
    keys: Option<Sender<u8>>,
    /// Recorder progress.
    pub status: Receiver<RecorderStatus>,
    /// Ticks and camera frames queued to the open episode.
    pub ticks: Receiver<Tick>,
    pub frames: Receiver<RgbdFrame>,
    /// The session's end.
    pub done: Job<Result<SessionReport, String>>,
}

impl CollectSession {
    /// Builds the recorder for `args` and starts it.
    pub fn start(args: &SessionOptions) -> anyhow::Result<Self> {
        let (status_tx, status) = unbounded();
        let (keys_tx, keys_rx) = unbounded();
        let keyboard = args.leader == LeaderKind::Keyboard;
        let (rec, _) = recorder(args, status_tx, keyboard.then_some(keys_rx))?;
        let (events, events_rx) = unbounded();
        let rec = rec.add_events(Box::new(GuiEvents(events_rx)));
        let (ticks_tx, ticks) = unbounded();
        let (frames_tx, frames) = unbounded();
        rec.sink().tap(ticks_tx, frames_tx);
        let done = Job::spawn("recording", move |_| {
            rec.run().map_err(|e| format!("{e:#}"))
        });
        Ok(Self {
            events,
            keys: keyboard.then_some(keys_tx),
            status,
            ticks,
            frames,
            done,
        })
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
