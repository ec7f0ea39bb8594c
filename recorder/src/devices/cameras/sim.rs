//! Simulated RGB-D cameras. The control loop publishes a [`WorldSnapshot`] on a
//! [`SnapshotBoard`]; each [`SimCamera`] renders the latest one on its own thread:
//! - real-time pacing: at `camera_hz` by its own absolute-deadline ticker, skipping a snapshot
//!   it has already rendered; the control loop never waits for it;
//! - simulated pacing (lockstep): every snapshot published on a camera-due tick is rendered,
//!   and the control loop waits until all cameras have handed their frame on.

use std::sync::{Arc, Condvar, Mutex};

use super::{Camera, CameraError};
use crate::clock::{Clock, Pacing, Ticker};
use crate::episode::CameraSpec;
use crate::sim::{SimWorld, StationCameras};
use crate::station::frame::RgbdFrame;

/// The world as it was at one control tick.
#[derive(Clone, Debug)]
pub struct WorldSnapshot {
    pub world: SimWorld,
    /// Stamp of the tick (ns): the frames' capture time.
    pub stamp_ns: u64,
    /// Control tick number.
    pub tick: u64,
    /// Changes whenever the objects change (new episode layout): meshes are rebuilt.
    pub layout: u64,
}

#[derive(Default)]
struct Board {
    latest: Option<Arc<WorldSnapshot>>,
    /// Lockstep: cameras that have rendered `latest`.
    done: usize,
    closed: bool,
}

/// Where the control loop leaves world snapshots for the cameras.
#[derive(Default)]
pub struct SnapshotBoard {
    board: Mutex<Board>,
    changed: Condvar,
}

impl SnapshotBoard {
    /// An empty board.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Replaces the latest snapshot (never blocks on a camera).
    pub fn publish(&self, snapshot: WorldSnapshot) {
        let mut b = self.board.lock().expect("snapshot board poisoned");
        b.latest = Some(Arc::new(snapshot));
        b.done = 0;
        self.changed.notify_all();
    }

    /// Lockstep: waits until `cameras` cameras have rendered the latest snapshot.
    pub fn wait_rendered(&self, cameras: usize) {
        let mut b = self.board.lock().expect("snapshot board poisoned");
        while b.done < cameras && !b.closed {
            b = self.changed.wait(b).expect("snapshot board poisoned");
        }
    }

    /// Closes the board: cameras return `None` from capture.
    pub fn close(&self) {
        self.board.lock().expect("snapshot board poisoned").closed = true;
        self.changed.notify_all();
    }

    /// Whether the board was closed (a lockstep camera failed, or the session ended).
    pub fn is_closed(&self) -> bool {
        self.board.lock().expect("snapshot board poisoned").closed
    }

    fn latest(&self) -> (Option<Arc<WorldSnapshot>>, bool) {
        let b = self.board.lock().expect("snapshot board poisoned");
        (b.latest.clone(), b.closed)
    }

    /// Waits for a snapshot newer than tick `after`.
    fn wait_newer(&self, after: Option<u64>) -> Option<Arc<WorldSnapshot>> {
        let mut b = self.board.lock().expect("snapshot board poisoned");
        loop {
            if b.closed {
                return None;
            }
            if let Some(s) = &b.latest
                && Some(s.tick) != after
            {
                return Some(s.clone());
            }
            b = self.changed.wait(b).expect("snapshot board poisoned");
        }
    }

    fn ack(&self) {
        let mut b = self.board.lock().expect("snapshot board poisoned");
        b.done += 1;
        self.changed.notify_all();
    }
}

/// One simulated camera of the station.
pub struct SimCamera {
    index: usize,
    spec: CameraSpec,
    board: Arc<SnapshotBoard>,
    pacing: Pacing,
    ticker: Ticker,
    renderer: Option<(u64, StationCameras)>,
    last_tick: Option<u64>,
    frame: RgbdFrame,
}

impl SimCamera {
    /// Camera `index` of `world`'s station, rendering snapshots from `board` at `camera_hz`
    /// (real time) or in lockstep (simulated pacing).
    pub fn new(
        world: &SimWorld,
        index: usize,
        board: Arc<SnapshotBoard>,
        clock: Clock,
        pacing: Pacing,
    ) -> Self {
        let cam = &world.station.cameras[index];
        Self {
            index,
            spec: CameraSpec {
                name: cam.name.clone(),
                intrinsics: cam.intrinsics,
                body_id: true,
            },
            board,
            pacing,
            ticker: Ticker::new(clock, world.station.camera_hz, pacing),
            renderer: None,
            last_tick: None,
            frame: RgbdFrame {
                camera: cam.name.clone(),
                stamp_ns: 0,
                width: 0,
                height: 0,
                color: Vec::new(),
                depth_mm: Vec::new(),
                body_id: Vec::new(),
            },
        }
    }

    fn render(&mut self, snap: &WorldSnapshot) -> Result<RgbdFrame, CameraError> {
        let err = |e: String| CameraError::Capture {
            camera: self.spec.name.clone(),
            message: e,
        };
        if self.renderer.as_ref().map(|r| r.0) != Some(snap.layout) {
            let r = StationCameras::new(&snap.world).map_err(|e| err(e.to_string()))?;
            self.renderer = Some((snap.layout, r));
        }
        let (_, r) = self.renderer.as_mut().expect("set above");
        r.render_into(&snap.world, self.index, &mut self.frame)
            .map_err(|e| err(e.to_string()))?;
        self.frame.stamp_ns = snap.stamp_ns;
        self.last_tick = Some(snap.tick);
        Ok(self.frame.clone())
    }
}

impl Camera for SimCamera {
    fn name(&self) -> &str {
        &self.spec.name
    }
    fn spec(&self) -> CameraSpec {
        self.spec.clone()
    }
    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        match self.pacing {
            Pacing::Simulated => {
                let Some(snap) = self.board.wait_newer(self.last_tick) else {
                    return Ok(None);
                };
                let frame = self.render(&snap);
                if frame.is_err() {
                    // Never leave the control loop waiting for a camera that failed.
                    self.board.close();
                }
                frame.map(Some)
            }
            Pacing::RealTime => loop {
                self.ticker.wait();
                let (snap, closed) = self.board.latest();
                if closed {
                    return Ok(None);
                }
                if let Some(snap) = snap
                    && Some(snap.tick) != self.last_tick
                {
                    return self.render(&snap).map(Some);
                }
            },
        }
    }
    fn frame_done(&mut self) {
        if self.pacing == Pacing::Simulated {
            self.board.ack();
        }
    }
}
