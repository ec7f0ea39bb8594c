//! Where a closed loop gets its camera frames: rendered from the simulated world, or the
//! latest frames of live cameras captured on their own threads, placed by the station's
//! camera mounts and the follower's current joint state. A live frame older than
//! [`LiveFrames::max_age`] is never paired with the present joint state: the query fails,
//! naming the camera and why its stream stopped.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use geomvla_recorder::devices::cameras::Camera;
use geomvla_recorder::devices::robot::Robot;
use geomvla_recorder::episode::jpeg::{RECORDED_JPEG_QUALITY, jpeg_round_trip};
use geomvla_recorder::sim::StationCameras;
use geomvla_recorder::station::StationConfig;
use geomvla_recorder::station::arm::JointState;
use geomvla_recorder::station::frame::RgbdFrame;
use nalgebra::Isometry3;

use crate::cloud::camera_frame;
use crate::debug_frame::CameraFrame;
use crate::error::ViewerError;

/// How long a live source waits for every camera's first frame.
const FIRST_FRAME_WAIT: Duration = Duration::from_secs(5);
/// Camera periods a live frame may age before it counts as stale (see [`LiveFrames::start`]).
const STALE_PERIODS: f64 = 5.0;
/// The shortest default staleness bound.
const MIN_MAX_AGE: Duration = Duration::from_millis(200);

/// Camera frames for the robot's current state.
pub trait CameraFeed {
    /// The cameras' current frames (station order), each placed in the world frame.
    fn frames(
        &mut self,
        robot: &dyn Robot,
        state: &JointState,
    ) -> Result<Vec<CameraFrame>, ViewerError>;
}

/// `T_base_cam` of a station camera with the first arm (the driven follower) at `state`;
/// `None` for a wrist camera on another arm.
pub fn camera_pose(
    station: &StationConfig,
    camera: usize,
    state: &JointState,
) -> Option<Isometry3<f64>> {
    station.cameras[camera].mount.t_base_cam(|arm| {
        (arm == 0).then(|| {
            let cfg = &station.arms[0];
            let q: [f64; 6] = std::array::from_fn(|i| state.position[i]);
            cfg.t_base_arm * cfg.follower.ee_pose(&q)
        })
    })
}

/// The simulated station's cameras, rendered on demand from the robot's world. Colour passes
/// through the episode writer's JPEG codec at [`RECORDED_JPEG_QUALITY`] by default, so a
/// policy trained on recorded episodes sees the images it was trained on (a policy trained on
/// them moved its chunk's endpoint by centimetres between a raw render and the same render
/// as recorded).
pub struct SimFrames {
    cams: Option<StationCameras>,
    jpeg_quality: Option<u8>,
}

impl Default for SimFrames {
    fn default() -> Self {
        Self {
            cams: None,
            jpeg_quality: Some(RECORDED_JPEG_QUALITY),
        }
    }
}

impl SimFrames {
    /// The renders as they are, without the JPEG round trip.
    pub fn raw() -> Self {
        Self {
            cams: None,
            jpeg_quality: None,
        }
    }
}

impl CameraFeed for SimFrames {
    fn frames(
        &mut self,
        robot: &dyn Robot,
        _state: &JointState,
    ) -> Result<Vec<CameraFrame>, ViewerError> {
        let world = robot
            .world()
            .ok_or_else(|| ViewerError::Sim("the robot is not the simulated station".into()))?;
        let sim = |e: geomvla_recorder::sim::SimCameraError| ViewerError::Sim(e.to_string());
        let cams = match &mut self.cams {
            Some(c) => c,
            None => self.cams.insert(StationCameras::new(world).map_err(sim)?),
        };
        world
            .station
            .cameras
            .iter()
            .enumerate()
            .map(|(c, cfg)| {
                let mut f = cams.render(world, c).map_err(sim)?;
                if let Some(q) = self.jpeg_quality {
                    f.color = jpeg_round_trip(&f.camera, &f.color, f.width, f.height, q)
                        .map_err(ViewerError::Sim)?;
                }
                Ok(camera_frame(&f, cfg.intrinsics, world.camera_pose(c)))
            })
            .collect()
    }
}

/// What a camera thread last handed over.
#[derive(Default)]
struct Latest {
    /// The newest frame and when it arrived.
    frame: Option<(RgbdFrame, Instant)>,
    /// Why the capture thread ended (a capture error, or the stream closing).
    ended: Option<String>,
}

type Slot = Arc<Mutex<Latest>>;

fn lock(slot: &Slot) -> std::sync::MutexGuard<'_, Latest> {
    // A capture thread that panicked holding the lock left a valid value behind.
    slot.lock().unwrap_or_else(|p| p.into_inner())
}

/// Live cameras, each captured on its own thread; [`CameraFeed::frames`] takes the latest,
/// and refuses one older than [`Self::max_age`].
pub struct LiveFrames {
    station: StationConfig,
    latest: Vec<(String, Slot)>,
    max_age: Duration,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl LiveFrames {
    /// Starts a capture thread per camera; each must be a camera of `station` (by name).
    /// A frame may age five camera periods of the station (at least 200 ms) before it is
    /// stale; [`Self::with_max_age`] sets another bound.
    pub fn start(
        station: &StationConfig,
        cameras: Vec<Box<dyn Camera>>,
    ) -> Result<Self, ViewerError> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut latest = Vec::new();
        let mut threads = Vec::new();
        for mut cam in cameras {
            let name = cam.name().to_string();
            if station.camera(&name).is_none() {
                return Err(ViewerError::Robot(format!(
                    "camera `{name}` is not in station `{}`",
                    station.name
                )));
            }
            let slot: Slot = Arc::default();
            let (s, st) = (slot.clone(), stop.clone());
            threads.push(
                std::thread::Builder::new()
                    .name(format!("camera-{name}"))
                    .spawn(move || {
                        while !st.load(Ordering::Relaxed) {
                            match cam.capture() {
                                Ok(Some(f)) => {
                                    lock(&s).frame = Some((f, Instant::now()));
                                    cam.frame_done();
                                }
                                Ok(None) => {
                                    lock(&s).ended = Some("its stream closed".into());
                                    break;
                                }
                                Err(e) => {
                                    lock(&s).ended = Some(format!("capture failed: {e}"));
                                    break;
                                }
                            }
                        }
                    })
                    .map_err(|e| ViewerError::Robot(format!("camera thread: {e}")))?,
            );
            latest.push((name, slot));
        }
        let period = 1.0 / station.camera_hz.max(1e-3);
        Ok(Self {
            station: station.clone(),
            latest,
            max_age: Duration::from_secs_f64(STALE_PERIODS * period).max(MIN_MAX_AGE),
            stop,
            threads,
        })
    }

    /// The same source with another staleness bound.
    pub fn with_max_age(mut self, max_age: Duration) -> Self {
        self.max_age = max_age;
        self
    }

    /// The oldest a frame may be when it is paired with the follower's present state.
    pub fn max_age(&self) -> Duration {
        self.max_age
    }
}

impl CameraFeed for LiveFrames {
    fn frames(
        &mut self,
        _robot: &dyn Robot,
        state: &JointState,
    ) -> Result<Vec<CameraFrame>, ViewerError> {
        let started = Instant::now();
        let mut out = Vec::new();
        for (name, slot) in &self.latest {
            let frame = loop {
                let latest = lock(slot);
                let why = || {
                    latest
                        .ended
                        .as_ref()
                        .map_or(String::new(), |e| format!(" ({e})"))
                };
                match &latest.frame {
                    Some((f, at)) if at.elapsed() <= self.max_age => break f.clone(),
                    Some((_, at)) if latest.ended.is_some() || started.elapsed() > self.max_age => {
                        return Err(ViewerError::Robot(format!(
                            "camera `{name}`: its latest frame is {} ms old, over the {} ms \
                             bound{}",
                            at.elapsed().as_millis(),
                            self.max_age.as_millis(),
                            why()
                        )));
                    }
                    None if latest.ended.is_some() || started.elapsed() > FIRST_FRAME_WAIT => {
                        return Err(ViewerError::Robot(format!(
                            "camera `{name}` delivered no frame{}{}",
                            if latest.ended.is_some() {
                                String::new()
                            } else {
                                format!(" in {} s", FIRST_FRAME_WAIT.as_secs())
                            },
                            why()
                        )));
                    }
                    // A frame is due within the bound: wait for it.
                    _ => {}
                }
                drop(latest);
                std::thread::sleep(Duration::from_millis(2));
            };
            let c = self
                .station
                .cameras
                .iter()
                .position(|c| &c.name == name)
                .expect("checked in start");
            let pose = camera_pose(&self.station, c, state).ok_or_else(|| {
                ViewerError::Robot(format!(
                    "camera `{name}` rides on an arm other than the driven follower"
                ))
            })?;
            out.push(camera_frame(
                &frame,
                self.station.cameras[c].intrinsics,
                pose,
            ));
        }
        Ok(out)
    }
}

impl Drop for LiveFrames {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
