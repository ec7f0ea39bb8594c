//! The background logger: debug frames go through a bounded queue to a thread that converts
//! and logs them, so the caller (a control loop, a replay) never waits on the viewer. When
//! the queue is full the frame is dropped and counted.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Sender, TrySendError, bounded};
use rerun::{RecordingStream, RecordingStreamResult};

use super::frame_log::{FrameLogOptions, FrameLogger};
use super::paths;
use crate::debug_frame::DebugFrame;
use crate::error::ViewerError;

/// Default queue length: a few frames of slack before frames are dropped.
pub const DEFAULT_QUEUE: usize = 4;

/// How long [`Logger::finish`] waits for the sink to flush.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(30);

enum Item {
    Frame(Box<DebugFrame>),
    Text {
        frame: u64,
        time_s: f64,
        level: &'static str,
        text: String,
    },
}

/// Counters of a [`Logger`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoggerStats {
    /// Frames handed to [`Logger::submit`].
    pub submitted: u64,
    /// Frames logged by the logger thread.
    pub logged: u64,
    /// Frames dropped because the queue was full.
    pub dropped: u64,
    /// Frames whose logging failed.
    pub errors: u64,
    /// Seconds the logger thread spent converting and logging frames.
    pub busy_s: f64,
}

impl LoggerStats {
    /// `N frames logged, M dropped, E failed`, as every command reports it.
    pub fn counts_text(&self) -> String {
        format!(
            "{} frames logged, {} dropped, {} failed",
            self.logged, self.dropped, self.errors
        )
    }
}

#[derive(Default)]
struct Counters {
    submitted: AtomicU64,
    logged: AtomicU64,
    dropped: AtomicU64,
    errors: AtomicU64,
    busy_ns: AtomicU64,
}

impl Counters {
    fn stats(&self) -> LoggerStats {
        LoggerStats {
            submitted: self.submitted.load(Ordering::Relaxed),
            logged: self.logged.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            errors: self.errors.load(Ordering::Relaxed),
            busy_s: self.busy_ns.load(Ordering::Relaxed) as f64 * 1e-9,
        }
    }
}

/// A Rerun logger thread behind a bounded queue.
pub struct Logger {
    tx: Option<Sender<Item>>,
    thread: Option<JoinHandle<()>>,
    counters: Arc<Counters>,
    rec: RecordingStream,
}

impl Logger {
    /// Starts the logger thread on `rec` with a queue of `capacity` frames.
    pub fn start(rec: RecordingStream, options: FrameLogOptions, capacity: usize) -> Self {
        let mut frames = FrameLogger::new(options);
        Self::start_with(rec, capacity, move |rec, f| frames.log(rec, f))
    }

    /// Starts the logger thread with `log_frame` doing the logging of each frame (the
    /// Rerun conversion of [`Logger::start`], or a stand-in in tests).
    pub fn start_with(
        rec: RecordingStream,
        capacity: usize,
        mut log_frame: impl FnMut(&RecordingStream, &DebugFrame) -> RecordingStreamResult<()>
        + Send
        + 'static,
    ) -> Self {
        let (tx, rx) = bounded::<Item>(capacity.max(1));
        let counters = Arc::new(Counters::default());
        let thread_rec = rec.clone();
        let c = counters.clone();
        let thread = std::thread::Builder::new()
            .name("geomvla-rerun".into())
            .spawn(move || {
                for item in rx {
                    let t = Instant::now();
                    let ok = match item {
                        Item::Frame(f) => {
                            let r = log_frame(&thread_rec, &f).and_then(|()| {
                                thread_rec.log(
                                    paths::logger_scalar("dropped"),
                                    &rerun::Scalars::single(
                                        c.dropped.load(Ordering::Relaxed) as f64
                                    ),
                                )
                            });
                            // Counted as logged only once Rerun took it; failures count as errors.
                            if r.is_ok() {
                                c.logged.fetch_add(1, Ordering::Relaxed);
                            }
                            r.is_ok()
                        }
                        Item::Text {
                            frame,
                            time_s,
                            level,
                            text,
                        } => {
                            thread_rec.set_time_sequence(paths::FRAME_TIMELINE, frame as i64);
                            thread_rec.set_duration_secs(paths::TIME_TIMELINE, time_s);
                            thread_rec
                                .log(paths::LOG, &rerun::TextLog::new(text).with_level(level))
                                .is_ok()
                        }
                    };
                    if !ok {
                        c.errors.fetch_add(1, Ordering::Relaxed);
                    }
                    c.busy_ns
                        .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
                }
            })
            .expect("spawning the Rerun logger thread");
        Self {
            tx: Some(tx),
            thread: Some(thread),
            counters,
            rec,
        }
    }

    /// Queues `frame` for logging; returns `false` (and counts a drop) when the queue is
    /// full. Never blocks.
    pub fn submit(&self, frame: DebugFrame) -> bool {
        self.counters.submitted.fetch_add(1, Ordering::Relaxed);
        let sent =
            self.tx
                .as_ref()
                .is_some_and(|tx| match tx.try_send(Item::Frame(Box::new(frame))) {
                    Ok(()) => true,
                    Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
                });
        if !sent {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
        }
        sent
    }

    /// Queues `frame`, waiting for queue space: for offline replays into a file, where every
    /// frame must arrive. Returns `false` only if the logger thread has stopped.
    pub fn submit_blocking(&self, frame: DebugFrame) -> bool {
        self.counters.submitted.fetch_add(1, Ordering::Relaxed);
        let sent = self
            .tx
            .as_ref()
            .is_some_and(|tx| tx.send(Item::Frame(Box::new(frame))).is_ok());
        if !sent {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
        }
        sent
    }

    /// Logs a text line on the `log` entity at the given step; waits for queue space (text
    /// lines are rare and must not be lost). `level` is a Rerun level (`INFO`, `WARN`, …).
    pub fn text(&self, frame: u64, time_s: f64, level: &'static str, text: impl Into<String>) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(Item::Text {
                frame,
                time_s,
                level,
                text: text.into(),
            });
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> LoggerStats {
        self.counters.stats()
    }

    /// The recording stream (for extra logging by the caller, e.g. a summary).
    pub fn recording(&self) -> &RecordingStream {
        &self.rec
    }

    /// Logs everything still queued, flushes the sink and returns the final counters.
    pub fn finish(mut self) -> Result<LoggerStats, ViewerError> {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.rec
            .flush_with_timeout(FLUSH_TIMEOUT)
            .map_err(|e| ViewerError::Sink {
                sink: "rerun".into(),
                message: format!("flush failed: {e}"),
            })?;
        Ok(self.counters.stats())
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_name_failed_frames_beside_logged_and_dropped() {
        let stats = LoggerStats {
            submitted: 6,
            logged: 3,
            dropped: 1,
            errors: 2,
            busy_s: 0.0,
        };
        assert_eq!(stats.counts_text(), "3 frames logged, 1 dropped, 2 failed");
    }
}
