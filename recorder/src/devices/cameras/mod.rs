//! Cameras of a recording: one [`Camera`] trait, the simulated RGB-D cameras ([`sim`]) that
//! render from a shared snapshot of the world on their own threads, and [`spawn`], the thread
//! that captures frames and hands them to the episode writer without ever blocking the
//! control loop.
//!
//! Real cameras: [`v4l2::V4l2Camera`] (a V4L2/UVC node: colour, MJPEG or YUYV, or depth,
//! `Z16`/`Y16`), and [`rgbd::RgbdPair`], a colour and a depth node paired by capture time
//! with the depth registered to the colour camera.

pub mod depth;
pub mod registration;
pub mod rgbd;
pub mod sim;
pub mod v4l2;
mod v4l2_abi;
mod v4l2_capture;
mod v4l2_decode;
mod v4l2_device;

pub use rgbd::RgbdPair;
pub use sim::{SimCamera, SnapshotBoard, WorldSnapshot};
pub use v4l2::V4l2Camera;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use thiserror::Error;

use crate::episode::CameraSpec;
use crate::episode::RecordingSink;
use crate::station::frame::RgbdFrame;

/// Errors of a camera.
#[derive(Debug, Error)]
pub enum CameraError {
    #[error("camera {camera}: {message}")]
    Capture { camera: String, message: String },
}

/// A camera delivering stamped frames.
pub trait Camera: Send {
    /// Name as in the station config (topics `/<name>/...`).
    fn name(&self) -> &str;
    /// Name, intrinsics and whether it produces body-id images.
    fn spec(&self) -> CameraSpec;
    /// Blocks until the next frame, stamped with its capture time (ns); `Ok(None)` once the
    /// camera is closed.
    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError>;
    /// Called after a captured frame was handed on (simulated lockstep cameras acknowledge it
    /// to the control loop).
    fn frame_done(&mut self) {}
    /// Frames dropped for want of a partner (a colour frame without depth near it in time,
    /// or depth no colour frame took); 0 for a single stream.
    fn unpaired(&self) -> u64 {
        0
    }
}

/// What a camera thread did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraStats {
    pub camera: String,
    /// Frames captured.
    pub captured: u64,
    /// Frames handed to an open episode.
    pub recorded: u64,
    /// Frames the writer dropped (queue full).
    pub dropped: u64,
    /// Frames dropped before that for want of a partner stream (see [`Camera::unpaired`]).
    pub unpaired: u64,
    /// The error that ended the thread, if any.
    pub error: Option<String>,
}

/// Runs `camera` on its own thread until `stop` is set or the camera closes; every frame goes
/// to `sink` (kept only while an episode is open).
pub fn spawn(
    mut camera: Box<dyn Camera>,
    sink: Arc<RecordingSink>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<JoinHandle<CameraStats>> {
    let name = camera.name().to_string();
    std::thread::Builder::new()
        .name(format!("camera-{name}"))
        .spawn(move || {
            let mut stats = CameraStats {
                camera: name,
                ..Default::default()
            };
            while !stop.load(Ordering::Relaxed) {
                match camera.capture() {
                    Ok(Some(frame)) => {
                        stats.captured += 1;
                        sink.note_unpaired(&stats.camera, frame.stamp_ns, camera.unpaired());
                        match sink.record_frame(frame) {
                            Some(true) => stats.recorded += 1,
                            Some(false) => stats.dropped += 1,
                            None => {}
                        }
                        camera.frame_done();
                    }
                    Ok(None) => break,
                    Err(e) => {
                        stats.error = Some(e.to_string());
                        break;
                    }
                }
            }
            stats.unpaired = camera.unpaired();
            stats
        })
}
