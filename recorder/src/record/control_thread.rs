//! The control thread: the teleop loop at the control rate, driving the
//! [`Lifecycle`] and feeding ticks to the open episode; its episode bookkeeping; and ending an
//! episode whose writer failed.

use std::sync::Arc;
use std::thread::JoinHandle;

use crossbeam_channel::Sender;

use super::threads::panic_text;
use super::{RecordError, RecordOptions, RecorderStatus};
use crate::clock::{TickTiming, Ticker};
use crate::devices::cameras::SnapshotBoard;
use crate::episode::RecordingSink;
use crate::episode::{EpisodeError, EpisodeMeta, EpisodeSummary, IndexEntry, Session};
use crate::lifecycle::{EventSource, Lifecycle, LifecycleEvent};
use crate::station::StationConfig;
use crate::teleop::{ControlLoop, ControlReport};

pub(super) struct ControlThread {
    pub(super) station: StationConfig,
    pub(super) control: ControlLoop,
    pub(super) options: RecordOptions,
    pub(super) events: Vec<Box<dyn EventSource>>,
    pub(super) sink: Arc<RecordingSink>,
    pub(super) status: Option<Sender<RecorderStatus>>,
    pub(super) board: Arc<SnapshotBoard>,
    pub(super) lockstep_cameras: usize,
    /// Whether the station's cameras render the simulated world.
    pub(super) sim_cameras: bool,
    pub(super) session: Session,
    pub(super) meta: EpisodeMeta,
}

/// The control thread's episode bookkeeping.
#[derive(Default)]
pub(super) struct Episodes {
    /// File number being recorded.
    pub(super) current: Option<u32>,
    /// Ticks since the current recording started.
    pub(super) step: usize,
    /// File numbers kept, in order.
    pub(super) kept: Vec<u32>,
    /// The episode being closed in the background.
    pub(super) finishing: Option<JoinHandle<Result<EpisodeSummary, EpisodeError>>>,
    pub(super) layout: u64,
}

impl ControlThread {
    pub(super) fn say(&self, s: RecorderStatus) {
        if let Some(tx) = &self.status {
            let _ = tx.send(s);
        }
    }

    /// Waits for the episode being closed and adds it to the index.
    pub(super) fn settle(&mut self, ep: &mut Episodes) -> Result<(), RecordError> {
        if let Some(h) = ep.finishing.take() {
            let summary = h
                .join()
                .map_err(|e| RecordError::Thread(panic_text(&e)))??;
            let entry = IndexEntry::from_summary(&summary);
            self.session.add(entry.clone())?;
            self.say(RecorderStatus::Saved(entry));
        }
        Ok(())
    }

    /// Runs the session from the tick of `first` on (the ticker, and the report of the ticks
    /// before it, come from the preview when there was one).
    pub(super) fn run(
        mut self,
        mut ticker: Ticker,
        first: TickTiming,
        mut report: ControlReport,
    ) -> Result<(Session, ControlReport), RecordError> {
        let (mut lifecycle, mut actions) = Lifecycle::start(self.options.lifecycle, first.stamp_ns);
        let mut ep = Episodes::default();
        let mut leader_done = false;
        let mut timing = first;
        let result = (|| -> Result<(), RecordError> {
            loop {
                let stamp = timing.stamp_ns;
                let mut events: Vec<LifecycleEvent> = self.control.leader.poll_events();
                for s in &mut self.events {
                    events.extend(s.poll_events());
                }
                if leader_done {
                    events.push(LifecycleEvent::LeaderDone);
                    leader_done = false;
                }
                actions.extend(lifecycle.update(stamp, &events));
                let mut stopped = false;
                for a in std::mem::take(&mut actions) {
                    stopped |= self.apply(a, stamp, &lifecycle, &mut ep)?;
                }
                if stopped {
                    return Ok(());
                }
                let recording = lifecycle.recording();
                let rec = self.control.tick(stamp, recording)?;
                self.sink.offer_live_tick(|| rec.to_tick());
                if let Some(why) = &rec.rejected {
                    report.rejected_ticks += 1;
                    report.first_rejection.get_or_insert_with(|| why.clone());
                }
                if recording {
                    ep.step += 1;
                    if self.sink.record_tick(rec.to_tick()) == Some(false) {
                        report.dropped_ticks += 1;
                    }
                    self.record_world(stamp, timing.index, ep.step, ep.layout)?;
                    leader_done = rec.leader_done;
                    if let Some(why) = self.sink.failure() {
                        return Err(self.writer_failed(why, &mut ep));
                    }
                } else {
                    self.show_world(stamp, timing.index, ep.layout);
                }
                self.control.advance();
                timing = ticker.wait();
                report.ticks += 1;
                report.jitter.push(timing.period_s);
            }
        })();
        // Close whatever is open, even after an error.
        if let Some(w) = self.sink.take() {
            drop(w);
        }
        let settled = self.settle(&mut ep);
        report.skipped = ticker.skipped;
        report.dropped_ticks += self.sink.deferred_dropped_ticks();
        result?;
        settled?;
        self.say(RecorderStatus::Stopped);
        Ok((self.session, report))
    }

    /// Ends the episode whose writer failed: the follower holds where it is, the episode is
    /// closed as far as the writer still can and indexed with the error (so the operator and
    /// the index both see it), and the session stops with that error.
    fn writer_failed(&mut self, why: String, ep: &mut Episodes) -> RecordError {
        let mut errors = vec![why.clone()];
        if let Err(e) = self.control.hold() {
            errors.push(format!("the hold failed: {e}"));
        }
        let n = ep.current.take().unwrap_or_default();
        if let Some(writer) = self.sink.take() {
            let health = writer.health();
            let duration_s = ep.step as f64 / self.station.control_hz;
            // A writer whose file thread died cannot write its final record; the file keeps
            // what reached its last closed chunk.
            let mut entry = match writer.finish(false, None) {
                Ok(summary) => IndexEntry::from_summary(&summary),
                Err(_) => IndexEntry {
                    episode: n,
                    file: Session::file_name(n),
                    task: self.meta.task.clone(),
                    instruction: self.meta.instruction.clone(),
                    success: false,
                    duration_s,
                    health,
                    error: None,
                },
            };
            entry.error = Some(why);
            match self.session.add(entry.clone()) {
                Ok(()) => self.say(RecorderStatus::Failed(entry)),
                Err(e) => errors.push(format!("the index was not updated: {e}")),
            }
        }
        RecordError::Writer {
            episode: n,
            message: errors.join("; "),
        }
    }
}
