//! The [`Recorder`]: a session configured (cameras, event sources, progress reports), then run
//! — the session directory opened, one thread per camera, the control thread, and their
//! results joined into a [`SessionReport`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crossbeam_channel::{Receiver, Sender};

use super::control_thread::ControlThread;
use super::preview::PreviewRun;
use super::threads::{joined_camera, panic_text};
use super::{RecordError, RecordOptions, RecorderStatus, SessionReport};
use crate::clock::{Clock, Pacing, Ticker};
use crate::devices::cameras::{self, Camera, CameraStats, SimCamera, SnapshotBoard};
use crate::episode::RecordingSink;
use crate::episode::{CameraSpec, EpisodeMeta, EpisodeStatus, Session};
use crate::lifecycle::EventSource;
use crate::station::StationConfig;
use crate::teleop::{ControlLoop, ControlReport};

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
    preview: Option<Receiver<RecordOptions>>,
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
            preview: None,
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

    /// Starts with a preview (real-time pacing only): the station runs, teleop on and the
    /// cameras capturing, with nothing recorded and no session directory, until `begin`
    /// brings the session's options (they replace the ones given to [`Recorder::new`]; the
    /// station's devices stay open) or is dropped, which ends the run with no session. A
    /// display watches it through the sink's live tap ([`RecordingSink::set_live_tap`]).
    pub fn with_preview(mut self, begin: Receiver<RecordOptions>) -> Self {
        self.preview = Some(begin);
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
    /// A preview that ended without a session reports no episodes and creates nothing.
    pub fn run(mut self) -> Result<SessionReport, RecordError> {
        if self.options.pacing == Pacing::Simulated && self.control.robot.world().is_none() {
            return Err(RecordError::Setup(
                "simulated pacing needs the simulated station (--robot sim)".into(),
            ));
        }
        if self.preview.is_some() && self.options.pacing != Pacing::RealTime {
            return Err(RecordError::Setup(
                "a preview runs in real time (not with --fast)".into(),
            ));
        }
        let session = match self.preview {
            Some(_) => None,
            None => Some(open_session(&self.options, self.status.as_ref())?),
        };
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
        let out = self.options.out.clone();
        let start = SessionStart {
            station: self.station,
            control: self.control,
            options: self.options,
            events: self.events,
            sink: self.sink.clone(),
            status: self.status,
            clock: self.clock,
            board: board.clone(),
            lockstep_cameras,
            sim_cameras: self.sim_cameras,
            specs,
            session,
            preview: self.preview,
        };
        let control = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || start.run())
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
            dir: session.as_ref().map_or(out, |s| s.dir().to_path_buf()),
            episodes: session.map(|s| s.entries().to_vec()).unwrap_or_default(),
            control,
            cameras,
        })
    }
}

/// Creates (or reopens) the session directory of `options` and reports episode files its
/// index does not know.
fn open_session(
    options: &RecordOptions,
    status: Option<&Sender<RecorderStatus>>,
) -> Result<Session, RecordError> {
    let session = Session::create(&options.out)?;
    let unindexed = session.unindexed()?;
    if !unindexed.is_empty()
        && let Some(tx) = status
    {
        let _ = tx.send(RecorderStatus::Unindexed(unindexed));
    }
    Ok(session)
}

/// Everything the control thread starts from: the preview when there is one, then the session.
struct SessionStart {
    station: StationConfig,
    control: ControlLoop,
    options: RecordOptions,
    events: Vec<Box<dyn EventSource>>,
    sink: Arc<RecordingSink>,
    status: Option<Sender<RecorderStatus>>,
    clock: Clock,
    board: Arc<SnapshotBoard>,
    lockstep_cameras: usize,
    /// Whether the station's cameras render the simulated world.
    sim_cameras: bool,
    specs: Vec<CameraSpec>,
    /// Opened already when there is no preview.
    session: Option<Session>,
    preview: Option<Receiver<RecordOptions>>,
}

impl SessionStart {
    fn run(mut self) -> Result<(Option<Session>, ControlReport), RecordError> {
        let hz = self.station.control_hz;
        let realtime = (self.options.pacing == Pacing::RealTime).then(|| {
            crate::teleop::realtime::make_realtime(crate::teleop::realtime::CONTROL_PRIORITY)
        });
        let mut ticker = Ticker::new(self.clock, hz, self.options.pacing);
        let report = ControlReport {
            jitter: crate::clock::JitterStats::new(hz),
            realtime,
            ..Default::default()
        };
        let mut first = ticker.wait();
        if let Some(begin) = self.preview.take() {
            let preview = PreviewRun {
                control: &mut self.control,
                events: &mut self.events,
                sink: &self.sink,
                board: self.sim_cameras.then_some(&*self.board),
                camera_hz: self.station.camera_hz,
                control_hz: hz,
                seed: self.options.seed,
            };
            let Some(options) = preview.run(&mut ticker, first, &begin)? else {
                return Ok((None, report));
            };
            // The devices, cameras and pacing are the preview's.
            self.options = RecordOptions {
                pacing: self.options.pacing,
                ..options
            };
            // Opened between two ticks; the session's report starts at its own first tick.
            let session = open_session(&self.options, self.status.as_ref())?;
            self.session = Some(session);
            ticker.skipped = 0;
            first = ticker.wait();
        }
        let session = match self.session.take() {
            Some(s) => s,
            None => open_session(&self.options, self.status.as_ref())?,
        };
        let meta = EpisodeMeta {
            episode: 0,
            task: self.options.task.clone(),
            instruction: self.options.instruction.clone(),
            robot: self.options.robot.clone(),
            station: self.station.name.clone(),
            arms: vec![self.control.robot.arm_name().to_string()],
            cameras: self.specs,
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
            sink: self.sink,
            status: self.status,
            board: self.board,
            lockstep_cameras: self.lockstep_cameras,
            sim_cameras: self.sim_cameras,
            session,
            meta,
        };
        let (session, report) = thread.run(ticker, first, report)?;
        Ok((Some(session), report))
    }
}
