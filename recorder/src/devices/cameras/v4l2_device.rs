//! A [`V4l2Camera`] opened: the device node, what it streams (colour or depth), and the
//! negotiation with the driver — capabilities, pixel format and size, frame rate, and the
//! memory-mapped buffers, queued and streaming.

use std::ffi::CString;
use std::os::raw::c_void;

use super::CameraError;
use super::depth::{PIX_Y16, PIX_Z16};
use super::v4l2_abi::{
    BUF_TYPE_VIDEO_CAPTURE, BUFFERS, Buffer, CAP_DEVICE_CAPS, CAP_STREAMING, CAP_VIDEO_CAPTURE,
    Capability, CaptureParm, FIELD_ANY, Format, MEMORY_MMAP, PIX_MJPEG, PIX_YUYV, PixFormat, QBUF,
    QUERYBUF, QUERYCAP, REQBUFS, RequestBuffers, S_FMT, S_PARM, STREAMON, StreamParm, os_err,
    xioctl, zeroed,
};
use crate::clock::Clock;
use crate::episode::CameraSpec;
use crate::station::pinhole::CameraIntrinsics;

/// What a V4L2 node streams.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Node {
    /// Colour: MJPEG, else YUYV.
    Color,
    /// Depth: `Z16`, else `Y16`, `unit_m` metres per count.
    Depth { unit_m: f64 },
}

impl Node {
    fn formats(self) -> [u32; 2] {
        match self {
            Self::Color => [PIX_MJPEG, PIX_YUYV],
            Self::Depth { .. } => [PIX_Z16, PIX_Y16],
        }
    }

    fn offered(self) -> &'static str {
        match self {
            Self::Color => "neither MJPEG nor YUYV",
            Self::Depth { .. } => "neither Z16 nor Y16 depth",
        }
    }
}

/// A V4L2 colour or depth node streaming into memory-mapped buffers.
pub struct V4l2Camera {
    pub(super) fd: i32,
    pub(super) device: String,
    pub(super) spec: CameraSpec,
    pub(super) node: Node,
    pub(super) pixelformat: u32,
    pub(super) bytes_per_line: usize,
    pub(super) maps: Vec<(*mut c_void, usize)>,
    pub(super) clock: Clock,
    pub(super) streaming: bool,
}

// SAFETY: the mapped buffers belong to this camera alone and are only touched through &mut self.
unsafe impl Send for V4l2Camera {}

impl V4l2Camera {
    /// Opens `device` (for example `/dev/video0`) as camera `name` at `width`×`height` and
    /// `fps`, preferring MJPEG, else YUYV. `intrinsics` are the camera's calibration (the
    /// size must match); the driver may only offer other sizes, which is an error.
    pub fn open(
        device: &str,
        name: &str,
        intrinsics: CameraIntrinsics,
        fps: f64,
        clock: Clock,
    ) -> Result<Self, CameraError> {
        Self::open_node(device, name, intrinsics, fps, clock, Node::Color)
    }

    /// Opens `device` as the depth node of camera `name` (`Z16`, else `Y16`) at the depth
    /// sensor's `intrinsics` size and `fps`; counts are `unit_m` metres each.
    pub fn open_depth(
        device: &str,
        name: &str,
        intrinsics: CameraIntrinsics,
        unit_m: f64,
        fps: f64,
        clock: Clock,
    ) -> Result<Self, CameraError> {
        if !(unit_m.is_finite() && unit_m > 0.0) {
            return Err(CameraError::Capture {
                camera: device.into(),
                message: format!(
                    "depth unit must be a positive number of metres per count, got {unit_m}"
                ),
            });
        }
        Self::open_node(device, name, intrinsics, fps, clock, Node::Depth { unit_m })
    }

    fn open_node(
        device: &str,
        name: &str,
        intrinsics: CameraIntrinsics,
        fps: f64,
        clock: Clock,
        node: Node,
    ) -> Result<Self, CameraError> {
        let path = CString::new(device).map_err(|_| CameraError::Capture {
            camera: device.into(),
            message: "device path contains a NUL byte".into(),
        })?;
        // SAFETY: plain open(2) of a NUL-terminated path.
        let fd = unsafe { libc::open(path.as_ptr(), libc::O_RDWR | libc::O_NONBLOCK) };
        if fd < 0 {
            return Err(os_err(device, "cannot open"));
        }
        let mut cam = Self {
            fd,
            device: device.to_string(),
            spec: CameraSpec {
                name: name.to_string(),
                intrinsics,
                body_id: false,
            },
            node,
            pixelformat: 0,
            bytes_per_line: 0,
            maps: Vec::new(),
            clock,
            streaming: false,
        };
        cam.setup(fps)?;
        Ok(cam)
    }

    fn setup(&mut self, fps: f64) -> Result<(), CameraError> {
        let dev = self.device.clone();
        let mut cap: Capability = zeroed();
        if xioctl(self.fd, QUERYCAP, &mut cap) < 0 {
            return Err(os_err(&dev, "not a V4L2 device (VIDIOC_QUERYCAP)"));
        }
        let caps = if cap.capabilities & CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        if caps & CAP_VIDEO_CAPTURE == 0 || caps & CAP_STREAMING == 0 {
            return Err(CameraError::Capture {
                camera: dev,
                message: "device cannot stream video capture".into(),
            });
        }
        let (w, h) = (self.spec.intrinsics.width, self.spec.intrinsics.height);
        let mut chosen = None;
        for pf in self.node.formats() {
            let mut f: Format = zeroed();
            f.kind = BUF_TYPE_VIDEO_CAPTURE;
            f.fmt.pix = PixFormat {
                width: w,
                height: h,
                pixelformat: pf,
                field: FIELD_ANY,
                ..zeroed()
            };
            if xioctl(self.fd, S_FMT, &mut f) == 0 {
                // SAFETY: S_FMT filled the `pix` member for a capture buffer type.
                let pix = unsafe { f.fmt.pix };
                if pix.pixelformat == pf {
                    chosen = Some(pix);
                    break;
                }
            }
        }
        let pix = chosen.ok_or_else(|| CameraError::Capture {
            camera: dev.clone(),
            message: format!("the driver offers {}", self.node.offered()),
        })?;
        if (pix.width, pix.height) != (w, h) {
            return Err(CameraError::Capture {
                camera: dev,
                message: format!(
                    "asked for {w}×{h}, the driver offers {}×{}; calibrate at that size",
                    pix.width, pix.height
                ),
            });
        }
        self.pixelformat = pix.pixelformat;
        self.bytes_per_line = pix.bytesperline as usize;
        let mut parm: StreamParm = zeroed();
        parm.kind = BUF_TYPE_VIDEO_CAPTURE;
        let mut capture: CaptureParm = zeroed();
        capture.timeperframe = [1000, (fps * 1000.0).round() as u32];
        parm.parm.capture = capture;
        // Frame-rate control is optional in V4L2; a driver without it keeps its default.
        let _ = xioctl(self.fd, S_PARM, &mut parm);
        let mut req = RequestBuffers {
            count: BUFFERS,
            kind: BUF_TYPE_VIDEO_CAPTURE,
            memory: MEMORY_MMAP,
            capabilities: 0,
            flags: 0,
            reserved: [0; 3],
        };
        if xioctl(self.fd, REQBUFS, &mut req) < 0 || req.count == 0 {
            return Err(os_err(&dev, "VIDIOC_REQBUFS"));
        }
        for i in 0..req.count {
            let mut b = self.empty_buffer(i);
            if xioctl(self.fd, QUERYBUF, &mut b) < 0 {
                return Err(os_err(&dev, "VIDIOC_QUERYBUF"));
            }
            // SAFETY: mapping the driver buffer at the offset it reported.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    b.length as usize,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    self.fd,
                    b.m.offset as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(os_err(&dev, "mmap"));
            }
            self.maps.push((ptr, b.length as usize));
            if xioctl(self.fd, QBUF, &mut b) < 0 {
                return Err(os_err(&dev, "VIDIOC_QBUF"));
            }
        }
        let mut kind = BUF_TYPE_VIDEO_CAPTURE as i32;
        if xioctl(self.fd, STREAMON, &mut kind) < 0 {
            return Err(os_err(&dev, "VIDIOC_STREAMON"));
        }
        self.streaming = true;
        Ok(())
    }

    pub(super) fn empty_buffer(&self, index: u32) -> Buffer {
        let mut b: Buffer = zeroed();
        b.index = index;
        b.kind = BUF_TYPE_VIDEO_CAPTURE;
        b.memory = MEMORY_MMAP;
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_device_is_a_clear_error() {
        let k = CameraIntrinsics::centred(640, 480, 500.0, 0.1, 1.0);
        let err = V4l2Camera::open("/dev/video-none", "front", k, 30.0, Clock::new())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("/dev/video-none") && err.contains("cannot open"),
            "{err}"
        );
    }

    #[test]
    fn a_depth_node_needs_a_device_and_a_positive_unit() {
        let k = CameraIntrinsics::centred(640, 480, 500.0, 0.1, 1.0);
        let open = |unit| {
            V4l2Camera::open_depth("/dev/video-none", "wrist", k, unit, 30.0, Clock::new())
                .err()
                .unwrap()
                .to_string()
        };
        let err = open(0.0001);
        assert!(
            err.contains("/dev/video-none") && err.contains("cannot open"),
            "{err}"
        );
        let err = open(0.0);
        assert!(err.contains("depth unit must be a positive"), "{err}");
    }
}
