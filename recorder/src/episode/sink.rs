//! The [`RecordingSink`] through which the control thread's ticks and the camera threads'
//! frames reach the open episode without blocking.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock, TryLockError};
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender, bounded};

use super::{BodyPose, EpisodeError, EpisodeWriter, LiveTap, Tick, Transform};
use crate::station::frame::RgbdFrame;

struct Open {
    writer: EpisodeWriter,
    start_ns: u64,
}

/// The open episode, shared by the control thread and the camera threads. Every call only
/// takes a short lock and queues (the writer never blocks); without an open episode items are
/// ignored. Taps copy what is queued (tests compare files against them).
///
/// The control thread never waits for that lock in real time: a camera thread can hold it
/// for milliseconds (queueing a frame wakes an encoder thread, which the scheduler may run
/// at once on the camera thread's core). When the lock is taken, the control thread's items
/// go to a lock-free side queue that the next holder of the lock writes first, in order.
pub struct RecordingSink {
    open: Mutex<Option<Open>>,
    wait_for_room: AtomicBool,
    deferred_tx: Sender<Deferred>,
    deferred_rx: Receiver<Deferred>,
    /// Deferred ticks the writer then dropped (its queue was full).
    deferred_dropped_ticks: AtomicU64,
    /// The open episode writer's first error (reset when an episode opens), and whether there
    /// is one (read by the control thread every tick without taking the lock).
    failure: Mutex<Option<String>>,
    failed: AtomicBool,
    tick_tap: Mutex<Option<Sender<Tick>>>,
    frame_tap: Mutex<Option<Sender<RgbdFrame>>>,
    /// Set once; read without a lock by the control and camera threads.
    live: OnceLock<LiveTap>,
}

/// Side-queue length: about five seconds of the control thread's items at 50 Hz.
const DEFERRED_CAPACITY: usize = 768;

/// An item of the control thread that waits in the side queue.
enum Deferred {
    Tick(Tick),
    Transforms(u64, Vec<Transform>),
    Bodies(u64, String, Vec<BodyPose>),
}

impl Deferred {
    fn stamp_ns(&self) -> u64 {
        match self {
            Self::Tick(t) => t.stamp_ns,
            Self::Transforms(s, _) | Self::Bodies(s, _, _) => *s,
        }
    }

    /// Queues the item in `o`'s writer: `None` when it predates the episode, else whether
    /// the writer queued it (`Ok(false)`: dropped, queue full) or its error.
    fn write(self, o: &mut Open) -> Option<Result<bool, EpisodeError>> {
        if self.stamp_ns() < o.start_ns {
            return None;
        }
        let w = &mut o.writer;
        Some(match self {
            Self::Tick(t) => w.record_tick(t),
            Self::Transforms(s, t) => w.record_transforms(s, t),
            Self::Bodies(s, frame, b) => w.record_body_poses(s, &frame, b),
        })
    }
}

impl Default for RecordingSink {
    fn default() -> Self {
        let (deferred_tx, deferred_rx) = bounded(DEFERRED_CAPACITY);
        Self {
            open: Mutex::default(),
            wait_for_room: AtomicBool::new(false),
            deferred_tx,
            deferred_rx,
            deferred_dropped_ticks: AtomicU64::new(0),
            failure: Mutex::default(),
            failed: AtomicBool::new(false),
            tick_tap: Mutex::default(),
            frame_tap: Mutex::default(),
            live: OnceLock::new(),
        }
    }
}

impl RecordingSink {
    /// Sends a copy of every queued tick and frame to these channels.
    pub fn tap(&self, ticks: Sender<Tick>, frames: Sender<RgbdFrame>) {
        *self.tick_tap.lock().expect("sink poisoned") = Some(ticks);
        *self.frame_tap.lock().expect("sink poisoned") = Some(frames);
    }

    /// Sends every tick and frame to `tap` from now on, whether an episode is open or not
    /// (a live display; see [`LiveTap`]). A sink has one live tap: `false` (and `tap`
    /// unused) when one was set already.
    pub fn set_live_tap(&self, tap: LiveTap) -> bool {
        self.live.set(tap).is_ok()
    }

    /// Offers the control thread's tick of this period to the live tap (built only when one
    /// is set and has room). The control thread calls it every tick, in every phase.
    pub fn offer_live_tick(&self, make: impl FnOnce() -> Tick) {
        if let Some(t) = self.live.get() {
            t.offer_tick(make);
        }
    }

    /// Simulated pacing: wait for room in the writer's queue instead of dropping (nothing runs
    /// against a wall clock there).
    pub fn set_wait_for_room(&self, wait: bool) {
        self.wait_for_room.store(wait, Ordering::Relaxed);
    }

    /// Opens an episode: items stamped before `start_ns` are ignored.
    pub fn open(&self, writer: EpisodeWriter, start_ns: u64) {
        let mut g = self.open.lock().expect("sink poisoned");
        *self.failure.lock().expect("sink poisoned") = None;
        self.failed.store(false, Ordering::Release);
        *g = Some(Open { writer, start_ns });
    }

    /// The open episode writer's first error: a write that failed (disk full, I/O error),
    /// its threads gone, or an item it refused (a frame of the wrong size or an unknown
    /// camera). The control thread ends the episode on it.
    pub fn failure(&self) -> Option<String> {
        if !self.failed.load(Ordering::Acquire) {
            return None;
        }
        self.failure.lock().expect("sink poisoned").clone()
    }

    /// What became of a write: `Some(true)` queued, `Some(false)` dropped (queue full),
    /// `None` not written (no episode, or the writer's error, kept as [`Self::failure`]).
    fn settle(&self, r: Option<Result<bool, EpisodeError>>) -> Option<bool> {
        match r? {
            Ok(queued) => Some(queued),
            Err(e) => {
                self.failure
                    .lock()
                    .expect("sink poisoned")
                    .get_or_insert_with(|| e.to_string());
                self.failed.store(true, Ordering::Release);
                None
            }
        }
    }

    /// Closes the episode (after writing what waits in the side queue) and returns its
    /// writer.
    pub fn take(&self) -> Option<EpisodeWriter> {
        let mut g = self.open.lock().expect("sink poisoned");
        self.drain(&mut g);
        g.take().map(|o| o.writer)
    }

    /// Deferred ticks that the writer dropped when they were written (queue full).
    pub fn deferred_dropped_ticks(&self) -> u64 {
        self.deferred_dropped_ticks.load(Ordering::Relaxed)
    }

    /// Writes the side queue into the open episode (or discards it when none is open).
    fn drain(&self, g: &mut Option<Open>) {
        while let Ok(item) = self.deferred_rx.try_recv() {
            let tick = matches!(item, Deferred::Tick(_));
            if let Some(o) = g.as_mut()
                && self.settle(item.write(o)) == Some(false)
                && tick
            {
                self.deferred_dropped_ticks.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The control thread's way in: never waits for a camera thread in real time. `None`
    /// without an open episode (when that is known) or on a writer error, `Some(false)` when
    /// dropped.
    fn hand_over(&self, item: Deferred) -> Option<bool> {
        if self.wait_for_room.load(Ordering::Relaxed) {
            // Simulated time: nothing runs against a wall clock, so wait (exact results).
            let mut g = self.open.lock().expect("sink poisoned");
            self.drain(&mut g);
            let o = g.as_mut()?;
            while !o.writer.has_room() {
                std::thread::sleep(Duration::from_micros(200));
            }
            return self.settle(item.write(o));
        }
        match self.open.try_lock() {
            Ok(mut g) => {
                self.drain(&mut g);
                let r = item.write(g.as_mut()?);
                self.settle(r)
            }
            Err(TryLockError::WouldBlock) => Some(self.deferred_tx.try_send(item).is_ok()),
            Err(TryLockError::Poisoned(_)) => panic!("sink poisoned"),
        }
    }

    /// Whether an episode is open.
    pub fn is_open(&self) -> bool {
        self.open.lock().expect("sink poisoned").is_some()
    }

    fn with(
        &self,
        stamp_ns: u64,
        f: impl FnOnce(&mut EpisodeWriter) -> Result<bool, EpisodeError>,
    ) -> Option<bool> {
        let mut g = self.open.lock().expect("sink poisoned");
        self.drain(&mut g);
        let o = g.as_mut()?;
        if stamp_ns < o.start_ns {
            return None;
        }
        if self.wait_for_room.load(Ordering::Relaxed) {
            while !o.writer.has_room() {
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        // The error is kept before the lock is released: otherwise the control thread could
        // write next, find the writer this call closed and keep its "already closed" as the
        // episode's first failure instead of the cause (seen once under load, disk full).
        let r = self.settle(Some(f(&mut o.writer)));
        drop(g);
        r
    }

    /// Queues a tick: `None` without an open episode or on a writer error (see
    /// [`Self::failure`]), `Some(false)` when dropped.
    pub fn record_tick(&self, tick: Tick) -> Option<bool> {
        let tap = self.tick_tap.lock().expect("sink poisoned").clone();
        let copy = tap.as_ref().map(|_| tick.clone());
        let r = self.hand_over(Deferred::Tick(tick));
        if r == Some(true)
            && let (Some(tx), Some(t)) = (tap, copy)
        {
            let _ = tx.send(t);
        }
        r
    }

    /// Queues a frame: `None` without an open episode or on a writer error (see
    /// [`Self::failure`]), `Some(false)` when dropped.
    pub fn record_frame(&self, frame: RgbdFrame) -> Option<bool> {
        if let Some(t) = self.live.get() {
            t.offer_frame(&frame);
        }
        let tap = self.frame_tap.lock().expect("sink poisoned").clone();
        let copy = tap.as_ref().map(|_| frame.clone());
        let r = self.with(frame.stamp_ns, |w| w.record_frame(frame));
        if r == Some(true)
            && let (Some(tx), Some(f)) = (tap, copy)
        {
            let _ = tx.send(f);
        }
        r
    }

    /// Notes `camera`'s running unpaired-frame count at `stamp_ns` in the open episode
    /// ([`EpisodeWriter::note_unpaired`]); nothing without one.
    pub fn note_unpaired(&self, camera: &str, stamp_ns: u64, total: u64) {
        self.with(stamp_ns, |w| {
            w.note_unpaired(camera, total);
            Ok(true)
        });
    }

    /// Queues `/tf` transforms.
    pub fn record_transforms(&self, stamp_ns: u64, t: Vec<Transform>) -> Option<bool> {
        self.hand_over(Deferred::Transforms(stamp_ns, t))
    }

    /// Queues simulator body poses in frame `frame_id`.
    pub fn record_body_poses(
        &self,
        stamp_ns: u64,
        frame_id: &str,
        bodies: Vec<BodyPose>,
    ) -> Option<bool> {
        self.hand_over(Deferred::Bodies(stamp_ns, frame_id.to_string(), bodies))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{ArmSample, EpisodeMeta, EpisodeReader, EpisodeStatus, WriterOptions};
    use crate::station::arm::JointState;

    fn meta() -> EpisodeMeta {
        EpisodeMeta {
            episode: 0,
            task: "stack_blocks".into(),
            instruction: "stack".into(),
            robot: "aloha2-sim".into(),
            station: "test".into(),
            arms: vec!["right".into()],
            cameras: vec![],
            control_hz: 50.0,
            camera_fps: 30.0,
            status: EpisodeStatus::Recording,
            success: None,
            health: None,
        }
    }

    fn tick(k: u64) -> Tick {
        let mut follower = JointState::default();
        follower.position[0] = k as f64 * 0.01;
        Tick {
            stamp_ns: 1_000 + k * 20_000_000,
            arms: vec![ArmSample {
                follower,
                leader: None,
                action: None,
                ee_pose: None,
            }],
        }
    }

    #[test]
    fn ticks_handed_over_while_a_camera_holds_the_lock_reach_the_file_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episode_000000.mcap");
        let writer = EpisodeWriter::create(&path, meta(), &[], WriterOptions::default()).unwrap();
        let sink = std::sync::Arc::new(RecordingSink::default());
        sink.open(writer, 0);
        assert_eq!(sink.record_tick(tick(0)), Some(true));
        // A camera thread holds the episode lock: the control thread's ticks do not wait.
        let held = sink.open.lock().unwrap();
        let s = sink.clone();
        let (tx, rx) = crossbeam_channel::bounded(1);
        std::thread::spawn(move || {
            let r: Vec<Option<bool>> = (1..4).map(|k| s.record_tick(tick(k))).collect();
            let _ = tx.send(r);
        });
        let results = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("record_tick waited for the camera thread's lock");
        assert_eq!(results, vec![Some(true); 3], "queued without waiting");
        drop(held);
        // The next holder writes them first; closing drains the rest.
        assert_eq!(sink.record_tick(tick(4)), Some(true));
        sink.take().unwrap().finish(true, None).unwrap();
        assert_eq!(sink.deferred_dropped_ticks(), 0);
        let reader = EpisodeReader::open(&path).unwrap();
        let q: Vec<f64> = reader
            .steps()
            .map(|s| s.unwrap().arms[0].follower.position[0])
            .collect();
        assert_eq!(q, [0.0, 0.01, 0.02, 0.03, 0.04]);
    }

    /// A frame the writer refuses is the episode's failure, reported at once, and not a
    /// queue drop; opening the next episode clears it.
    #[test]
    fn a_refused_frame_is_a_failure_not_a_drop() {
        let dir = tempfile::tempdir().unwrap();
        let create = |n: &str| {
            EpisodeWriter::create(&dir.path().join(n), meta(), &[], WriterOptions::default())
                .unwrap()
        };
        let sink = RecordingSink::default();
        sink.open(create("episode_000000.mcap"), 0);
        assert_eq!(sink.failure(), None);
        let frame = RgbdFrame {
            camera: "thermal".into(),
            stamp_ns: 5_000,
            ..RgbdFrame::default()
        };
        assert_eq!(sink.record_frame(frame), None, "neither queued nor dropped");
        let why = sink.failure().unwrap_or_default();
        assert!(why.contains("unknown camera `thermal`"), "{why}");
        // Later items do not replace the first error.
        assert_eq!(sink.record_tick(tick(0)), Some(true));
        assert_eq!(sink.failure().as_deref(), Some(why.as_str()));
        sink.take().unwrap().finish(false, None).unwrap();
        sink.open(create("episode_000001.mcap"), 0);
        assert_eq!(sink.failure(), None);
    }
}
