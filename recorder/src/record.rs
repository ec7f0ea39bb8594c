//! A recording session, the one code path behind `geomvla record` (and a future GUI): the
//! control thread runs the teleop loop at the control rate and drives the [`Lifecycle`];
//! camera threads capture frames; every kept episode is one `episode_NNNNNN.mcap` in a
//! [`Session`] directory with its index line.
//!
//! Pacing: [`Pacing::RealTime`] (default) paces ticks by the wall clock at the station's
//! control rate and lets cameras run at `camera_hz` on their own clocks. [`Pacing::Simulated`]
//! (simulated station only, for unattended dataset generation) runs as fast as the CPU allows:
//! stamps advance by exactly one period per tick and the cameras render in lockstep on the
//! ticks where they are due, so the data equal a real-time run without drops.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use crossbeam_channel::Sender;
use thiserror::Error;

use crate::clock::{Clock, Pacing, Ticker};
use crate::devices::cameras::{self, Camera, CameraStats, SimCamera, SnapshotBoard, WorldSnapshot};
use crate::episode::RecordingSink;
use crate::episode::{
    BodyPose, EpisodeAttachment, EpisodeError, EpisodeMeta, EpisodeStatus, EpisodeSummary,
    EpisodeWriter, IndexEntry, Session, Transform, WriterOptions, arm_base_frame_id,
    camera_frame_id,
};
use crate::lifecycle::{EventSource, Lifecycle, LifecycleAction, LifecycleConfig, LifecycleEvent};
use crate::sim::{Task, camera_due};
use crate::station::StationConfig;
use crate::teleop::{ControlLoop, ControlReport, TeleopError};

/// Name of the station base frame in `/tf`.
pub const BASE_FRAME: &str = "base";

/// Errors of a recording session.
#[derive(Debug, Error)]
pub enum RecordError {
    #[error(transparent)]
    Teleop(#[from] TeleopError),
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    #[error("{0}")]
    Setup(String),
    #[error("a recorder thread panicked: {0}")]
    Thread(String),
    /// The episode writer failed mid-episode; the episode was ended and indexed with the
    /// error, the follower held and the session stopped.
    #[error("episode {episode} stopped: {message}; the follower holds, the session stopped")]
    Writer { episode: u32, message: String },
}

/// What a session records.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    /// Task name stored in every episode.
    pub task: String,
    /// Instruction stored in every episode.
    pub instruction: String,
    /// Simulated task: its layouts and success predicate (for unmarked episodes).
    pub sim_task: Option<Task>,
    /// Robot name stored in the episodes (`aloha2-sim`, `aloha2`).
    pub robot: String,
    /// Episode slot k of a simulated session uses the layout of seed `seed + k`.
    pub seed: u64,
    pub lifecycle: LifecycleConfig,
    pub pacing: Pacing,
    pub writer: WriterOptions,
    /// `false`: run everything but write no MCAP (benchmark baseline).
    pub write: bool,
    /// Session directory.
    pub out: PathBuf,
}

/// Progress reports for a UI.
#[derive(Clone, Debug, PartialEq)]
pub enum RecorderStatus {
    /// At start: episode files the session's index does not know (cut off by a crash); they
    /// are kept as they are and new episodes are numbered after them.
    Unindexed(Vec<String>),
    Countdown {
        slot: u32,
    },
    Recording {
        episode: u32,
    },
    Saved(IndexEntry),
    /// The writer failed: the episode ended early (indexed with the error) and the session
    /// stops with the follower holding.
    Failed(IndexEntry),
    Discarded {
        episode: u32,
    },
    Reset,
    Stopped,
}

/// What a finished session did.
#[derive(Clone, Debug)]
pub struct SessionReport {
    pub dir: PathBuf,
    /// The index after the session.
    pub episodes: Vec<IndexEntry>,
    pub control: ControlReport,
    pub cameras: Vec<CameraStats>,
}

/// A recording session, configured then [`Recorder::run`].
pub struct Recorder {
    station: StationConfig,
    control: ControlLoop,
    options: RecordOptions,
    cameras: Vec<Box<dyn Camera>>,
    sim_cameras: bool,
    events: Vec<Box<dyn EventSource>>,
    sink: Arc<RecordingSink>,
    status: Option<Sender<RecorderStatus>>,
    clock: Clock,
}

impl Recorder {
    /// A session of `control` on `station`.
    pub fn new(station: StationConfig, control: ControlLoop, options: RecordOptions) -> Self {
        Self {
            station,
            control,
            options,
            cameras: Vec::new(),
            sim_cameras: false,
            events: Vec::new(),
            sink: Arc::new(RecordingSink::default()),
            status: None,
            clock: Clock::new(),
        }
    }

    /// Renders every station camera from the simulated world (simulated robot only).
    pub fn with_sim_cameras(mut self) -> Self {
        self.sim_cameras = true;
        self
    }

    /// Adds a camera with its own capture thread.
    pub fn add_camera(mut self, camera: Box<dyn Camera>) -> Self {
        self.cameras.push(camera);
        self
    }

    /// Adds a source of lifecycle events (keyboard, gamepad, GUI).
    pub fn add_events(mut self, source: Box<dyn EventSource>) -> Self {
        self.events.push(source);
        self
    }

    /// Sends progress to `tx`.
    pub fn with_status(mut self, tx: Sender<RecorderStatus>) -> Self {
        self.status = Some(tx);
        self
    }

    /// The clock that stamps ticks (give it to real cameras).
    pub fn clock(&self) -> Clock {
        self.clock
    }

    /// The sink shared with the cameras (tests tap it).
    pub fn sink(&self) -> Arc<RecordingSink> {
        self.sink.clone()
    }

    /// Runs the session to its end: the control loop on its own thread, one thread per camera.
    pub fn run(mut self) -> Result<SessionReport, RecordError> {
        if self.options.pacing == Pacing::Simulated && self.control.robot.world().is_none() {
            return Err(RecordError::Setup(
                "simulated pacing needs the simulated station (--robot sim)".into(),
            ));
        }
        let session = Session::create(&self.options.out)?;
        let unindexed = session.unindexed()?;
        if !unindexed.is_empty()
            && let Some(tx) = &self.status
        {
            let _ = tx.send(RecorderStatus::Unindexed(unindexed));
        }
        self.sink
            .set_wait_for_room(self.options.pacing == Pacing::Simulated);
        let stop = Arc::new(AtomicBool::new(false));
        let board = SnapshotBoard::new();
        let mut cams = std::mem::take(&mut self.cameras);
        if self.sim_cameras {
            let world = self.control.robot.world().ok_or_else(|| {
                RecordError::Setup("simulated cameras need the simulated station".into())
            })?;
            for i in 0..world.station.cameras.len() {
                cams.push(Box::new(SimCamera::new(
                    world,
                    i,
                    board.clone(),
                    self.clock,
                    self.options.pacing,
                )));
            }
        }
        let specs: Vec<_> = cams.iter().map(|c| c.spec()).collect();
        let lockstep_cameras = if self.options.pacing == Pacing::Simulated {
            cams.len()
        } else {
            0
        };
        let mut camera_threads = Vec::new();
        for cam in cams {
            let name = cam.name().to_string();
            let handle = cameras::spawn(cam, self.sink.clone(), stop.clone())
                .map_err(|e| RecordError::Setup(format!("camera thread: {e}")))?;
            camera_threads.push((name, handle));
        }
        let meta = EpisodeMeta {
            episode: 0,
            task: self.options.task.clone(),
            instruction: self.options.instruction.clone(),
            robot: self.options.robot.clone(),
            station: self.station.name.clone(),
            arms: vec![self.control.robot.arm_name().to_string()],
            cameras: specs,
            control_hz: self.station.control_hz,
            camera_fps: self.station.camera_hz,
            status: EpisodeStatus::Recording,
            success: None,
            health: None,
        };
        let thread = ControlThread {
            station: self.station,
            control: self.control,
            options: self.options,
            events: self.events,
            sink: self.sink.clone(),
            status: self.status,
            clock: self.clock,
            board: board.clone(),
            lockstep_cameras,
            session,
            meta,
        };
        let control = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || thread.run())
            .map_err(|e| RecordError::Setup(format!("control thread: {e}")))?;
        let result = control.join();
        stop.store(true, Ordering::Relaxed);
        board.close();
        let cameras: Vec<CameraStats> = camera_threads
            .into_iter()
            .map(|(camera, h)| joined_camera(camera, h.join()))
            .collect();
        let (session, control) = result.map_err(|e| RecordError::Thread(panic_text(&e)))??;
        Ok(SessionReport {
            dir: session.dir().to_path_buf(),
            episodes: session.entries().to_vec(),
            control,
            cameras,
        })
    }
}

/// A camera thread's statistics; a thread that panicked is a failed camera, not zero frames.
pub fn joined_camera(camera: String, joined: std::thread::Result<CameraStats>) -> CameraStats {
    joined.unwrap_or_else(|e| CameraStats {
        camera,
        error: Some(format!("camera thread panicked: {}", panic_text(&e))),
        ..Default::default()
    })
}

fn panic_text(e: &Box<dyn std::any::Any + Send>) -> String {
    e.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| e.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

struct ControlThread {
    station: StationConfig,
    control: ControlLoop,
    options: RecordOptions,
    events: Vec<Box<dyn EventSource>>,
    sink: Arc<RecordingSink>,
    status: Option<Sender<RecorderStatus>>,
    clock: Clock,
    board: Arc<SnapshotBoard>,
    lockstep_cameras: usize,
    session: Session,
    meta: EpisodeMeta,
}

/// The control thread's episode bookkeeping.
#[derive(Default)]
struct Episodes {
    /// File number being recorded.
    current: Option<u32>,
    /// Ticks since the current recording started.
    step: usize,
    /// File numbers kept, in order.
    kept: Vec<u32>,
    /// The episode being closed in the background.
    finishing: Option<JoinHandle<Result<EpisodeSummary, EpisodeError>>>,
    layout: u64,
}

impl ControlThread {
    fn say(&self, s: RecorderStatus) {
        if let Some(tx) = &self.status {
            let _ = tx.send(s);
        }
    }

    /// Waits for the episode being closed and adds it to the index.
    fn settle(&mut self, ep: &mut Episodes) -> Result<(), RecordError> {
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

    fn run(mut self) -> Result<(Session, ControlReport), RecordError> {
        let hz = self.station.control_hz;
        let realtime = (self.options.pacing == Pacing::RealTime).then(|| {
            crate::teleop::realtime::make_realtime(crate::teleop::realtime::CONTROL_PRIORITY)
        });
        let mut ticker = Ticker::new(self.clock, hz, self.options.pacing);
        let mut report = ControlReport {
            jitter: crate::clock::JitterStats::new(hz),
            realtime,
            ..Default::default()
        };
        let first = ticker.wait();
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

    /// Publishes the world for the cameras and records `/tf` and body poses.
    fn record_world(
        &mut self,
        stamp: u64,
        tick: u64,
        step: usize,
        layout: u64,
    ) -> Result<(), RecordError> {
        let Some(world) = self.control.robot.world() else {
            return Ok(());
        };
        let lockstep = self.lockstep_cameras > 0;
        let due = camera_due(step, self.station.control_hz, self.station.camera_hz);
        let mut transforms: Vec<Transform> = (0..world.station.cameras.len())
            .map(|c| Transform {
                parent: BASE_FRAME.into(),
                child: camera_frame_id(&world.station.cameras[c].name),
                t_parent_child: world.camera_pose(c),
            })
            .collect();
        for a in &world.station.arms {
            transforms.push(Transform {
                parent: BASE_FRAME.into(),
                child: arm_base_frame_id(&a.name),
                t_parent_child: a.t_base_arm,
            });
        }
        let bodies: Vec<BodyPose> = world
            .body_poses()
            .into_iter()
            .map(|b| BodyPose {
                id: b.id,
                name: b.name,
                t_frame_body: b.pose,
            })
            .collect();
        if !lockstep || due {
            let snapshot = WorldSnapshot {
                world: world.clone(),
                stamp_ns: stamp,
                tick,
                layout,
            };
            self.board.publish(snapshot);
        }
        self.sink.record_transforms(stamp, transforms);
        self.sink.record_body_poses(stamp, BASE_FRAME, bodies);
        if lockstep && due {
            self.board.wait_rendered(self.lockstep_cameras);
            if self.board.is_closed() {
                return Err(RecordError::Setup(
                    "a simulated camera failed (see the camera report)".into(),
                ));
            }
        }
        Ok(())
    }

    /// Carries out one lifecycle action; `true` when the session is over.
    fn apply(
        &mut self,
        a: LifecycleAction,
        stamp: u64,
        lifecycle: &Lifecycle,
        ep: &mut Episodes,
    ) -> Result<bool, RecordError> {
        match a {
            LifecycleAction::PrepareScene => {
                self.control
                    .prepare_episode(self.options.seed + lifecycle.kept() as u64);
                ep.layout += 1;
                self.say(RecorderStatus::Countdown {
                    slot: lifecycle.kept(),
                });
            }
            LifecycleAction::StartRecording { .. } => {
                self.settle(ep)?;
                let n = self.session.next_episode()?;
                if self.options.write {
                    let mut meta = self.meta.clone();
                    meta.episode = n;
                    let mut attachments = vec![EpisodeAttachment {
                        name: crate::episode::station::STATION_ATTACHMENT.into(),
                        media_type: "application/toml".into(),
                        data: self.station.source_text.clone().into_bytes(),
                    }];
                    for arm in &self.station.arms {
                        attachments.extend(arm.urdf_files.iter().map(|(name, text)| {
                            EpisodeAttachment {
                                name: name.clone(),
                                media_type: "application/xml".into(),
                                data: text.clone().into_bytes(),
                            }
                        }));
                    }
                    let writer = EpisodeWriter::create(
                        &self.session.episode_path(n),
                        meta,
                        &attachments,
                        self.options.writer.clone(),
                    )?;
                    self.sink.open(writer, stamp);
                }
                self.control.start_episode()?;
                ep.current = Some(n);
                ep.step = 0;
                self.say(RecorderStatus::Recording { episode: n });
            }
            LifecycleAction::FinishEpisode { success } => {
                let auto = match (self.options.sim_task, self.control.robot.world()) {
                    (Some(task), Some(world)) => Some(task.success(world)),
                    _ => None,
                };
                let success = success.or(auto).unwrap_or(false);
                if let Some(n) = ep.current.take() {
                    ep.kept.push(n);
                }
                if let Some(writer) = self.sink.take() {
                    self.settle(ep)?;
                    ep.finishing = Some(
                        std::thread::Builder::new()
                            .name("episode-finish".into())
                            .spawn(move || writer.finish(success, None))
                            .map_err(|e| RecordError::Setup(format!("finish thread: {e}")))?,
                    );
                }
                self.say(RecorderStatus::Reset);
            }
            LifecycleAction::DiscardRecording => {
                // Dropping closes the file (waits for the writer threads), then it is deleted.
                drop(self.sink.take());
                if let Some(n) = ep.current.take() {
                    self.session.discard(n)?;
                    self.say(RecorderStatus::Discarded { episode: n });
                }
            }
            LifecycleAction::DiscardLast => {
                self.settle(ep)?;
                if let Some(n) = ep.kept.pop() {
                    self.session.discard(n)?;
                    self.say(RecorderStatus::Discarded { episode: n });
                }
            }
            LifecycleAction::Stop => return Ok(true),
        }
        Ok(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_thread_that_panics_is_reported_as_a_failed_camera() {
        let joined = std::thread::spawn(|| -> CameraStats { panic!("sensor gone") }).join();
        let stats = joined_camera("wrist".into(), joined);
        assert_eq!(stats.camera, "wrist");
        let error = stats.error.unwrap_or_default();
        assert!(
            error.contains("panicked") && error.contains("sensor gone"),
            "{error}"
        );
    }
}
