//! Cameras through Video4Linux2 (UVC), with libc ioctls and memory-mapped buffers — no
//! bindgen, no libclang. A colour node streams MJPEG (decoded with `image`) or YUYV 4:2:2, and
//! its frames' depth is [`DEPTH_INVALID`]; a depth node ([`V4l2Camera::open_depth`]) streams
//! `Z16` or `Y16` counts, decoded to millimetres with the configured unit, and its frames have
//! no colour ([`super::rgbd::RgbdPair`] pairs the two). Frames are stamped with the driver's
//! capture time (the buffer's CLOCK_MONOTONIC timestamp mapped onto the recorder's [`Clock`]).
//!
//! Struct layouts and ioctl numbers are the kernel's `videodev2.h` ABI on 64-bit Linux; the
//! unit tests pin the struct sizes. Not yet exercised against a physical camera here (the
//! development machine has no `/dev/video*`).

use std::ffi::CString;
use std::os::raw::{c_ulong, c_void};

use super::depth::{PIX_Y16, PIX_Z16, decode_depth16};
use super::{Camera, CameraError};
use crate::clock::Clock;
use crate::episode::CameraSpec;
use crate::station::frame::{DEPTH_INVALID, RgbdFrame};
use crate::station::pinhole::CameraIntrinsics;

const fn fourcc(s: &[u8; 4]) -> u32 {
    (s[0] as u32) | (s[1] as u32) << 8 | (s[2] as u32) << 16 | (s[3] as u32) << 24
}
/// `V4L2_PIX_FMT_MJPEG`.
pub const PIX_MJPEG: u32 = fourcc(b"MJPG");
/// `V4L2_PIX_FMT_YUYV`.
pub const PIX_YUYV: u32 = fourcc(b"YUYV");

const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
const MEMORY_MMAP: u32 = 1;
const FIELD_ANY: u32 = 0;
const CAP_VIDEO_CAPTURE: u32 = 0x1;
const CAP_STREAMING: u32 = 0x0400_0000;
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;
const BUFFERS: u32 = 4;

#[repr(C)]
struct Capability {
    driver: [u8; 16],
    card: [u8; 32],
    bus_info: [u8; 32],
    version: u32,
    capabilities: u32,
    device_caps: u32,
    reserved: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct PixFormat {
    width: u32,
    height: u32,
    pixelformat: u32,
    field: u32,
    bytesperline: u32,
    sizeimage: u32,
    colorspace: u32,
    private: u32,
    flags: u32,
    ycbcr_enc: u32,
    quantization: u32,
    xfer_func: u32,
}

/// `struct v4l2_format`: the union is 200 bytes and 8-aligned (it holds pointers).
#[repr(C)]
struct Format {
    kind: u32,
    fmt: FormatUnion,
}

#[repr(C)]
union FormatUnion {
    pix: PixFormat,
    raw: [u8; 200],
    _align: [u64; 25],
}

#[repr(C)]
struct RequestBuffers {
    count: u32,
    kind: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Timecode {
    kind: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

#[repr(C)]
#[derive(Clone, Copy)]
union BufferM {
    offset: u32,
    userptr: c_ulong,
    fd: i32,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Buffer {
    index: u32,
    kind: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: libc::timeval,
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    m: BufferM,
    length: u32,
    reserved2: u32,
    request_fd: i32,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct CaptureParm {
    capability: u32,
    capturemode: u32,
    timeperframe: [u32; 2],
    extendedmode: u32,
    readbuffers: u32,
    reserved: [u32; 4],
}

#[repr(C)]
struct StreamParm {
    kind: u32,
    parm: StreamParmUnion,
}

#[repr(C)]
union StreamParmUnion {
    capture: CaptureParm,
    raw: [u8; 200],
}

const fn ioc(dir: u32, nr: u32, size: usize) -> c_ulong {
    ((dir << 30) | ((size as u32) << 16) | ((b'V' as u32) << 8) | nr) as c_ulong
}
const READ: u32 = 2;
const WRITE: u32 = 1;
const QUERYCAP: c_ulong = ioc(READ, 0, std::mem::size_of::<Capability>());
const S_FMT: c_ulong = ioc(READ | WRITE, 5, std::mem::size_of::<Format>());
const REQBUFS: c_ulong = ioc(READ | WRITE, 8, std::mem::size_of::<RequestBuffers>());
const QUERYBUF: c_ulong = ioc(READ | WRITE, 9, std::mem::size_of::<Buffer>());
const QBUF: c_ulong = ioc(READ | WRITE, 15, std::mem::size_of::<Buffer>());
const DQBUF: c_ulong = ioc(READ | WRITE, 17, std::mem::size_of::<Buffer>());
const STREAMON: c_ulong = ioc(WRITE, 18, std::mem::size_of::<i32>());
const STREAMOFF: c_ulong = ioc(WRITE, 19, std::mem::size_of::<i32>());
const S_PARM: c_ulong = ioc(READ | WRITE, 22, std::mem::size_of::<StreamParm>());

/// What a V4L2 node streams.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Node {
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
    fd: i32,
    device: String,
    spec: CameraSpec,
    node: Node,
    pixelformat: u32,
    bytes_per_line: usize,
    maps: Vec<(*mut c_void, usize)>,
    clock: Clock,
    streaming: bool,
}

// SAFETY: the mapped buffers belong to this camera alone and are only touched through &mut self.
unsafe impl Send for V4l2Camera {}

/// Kernel structs for which all-zero bytes are a valid value.
///
/// # Safety
/// Implement only for `repr(C)` plain data: integers, arrays and unions of such, and
/// `timeval`; no references, no `NonZero*`, no enums, no pointers that are dereferenced.
unsafe trait Zeroable: Sized {}

// SAFETY: each is a `repr(C)` struct or union of integers, integer arrays, `timeval` and other
// types of this list (`BufferM::userptr` is an address the kernel reads, never dereferenced here).
unsafe impl Zeroable for Capability {}
// SAFETY: as above.
unsafe impl Zeroable for PixFormat {}
// SAFETY: as above.
unsafe impl Zeroable for Format {}
// SAFETY: as above.
unsafe impl Zeroable for Buffer {}
// SAFETY: as above.
unsafe impl Zeroable for CaptureParm {}
// SAFETY: as above.
unsafe impl Zeroable for StreamParm {}

/// An all-zero kernel struct (only for [`Zeroable`] types, so no reference or other type with
/// invalid all-zero values can be made this way).
fn zeroed<T: Zeroable>() -> T {
    // SAFETY: `T: Zeroable` promises all-zero bytes are a valid `T`.
    unsafe { std::mem::zeroed() }
}

fn os_err(device: &str, what: &str) -> CameraError {
    CameraError::Capture {
        camera: device.to_string(),
        message: format!("{what}: {}", std::io::Error::last_os_error()),
    }
}

fn xioctl<T>(fd: i32, req: c_ulong, arg: &mut T) -> i32 {
    loop {
        // SAFETY: `arg` is a live, correctly sized struct for `req` (sizes are encoded in the
        // request number and pinned by tests).
        let r = unsafe { libc::ioctl(fd, req as _, arg as *mut T as *mut c_void) };
        if r == -1 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR) {
            continue;
        }
        return r;
    }
}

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

    fn empty_buffer(&self, index: u32) -> Buffer {
        let mut b: Buffer = zeroed();
        b.index = index;
        b.kind = BUF_TYPE_VIDEO_CAPTURE;
        b.memory = MEMORY_MMAP;
        b
    }

    fn decode(&self, data: &[u8], stamp_ns: u64) -> Result<RgbdFrame, CameraError> {
        let (w, h) = (self.spec.intrinsics.width, self.spec.intrinsics.height);
        let n = w as usize * h as usize;
        if let Node::Depth { unit_m } = self.node {
            let depth_mm =
                decode_depth16(data, w as usize, h as usize, self.bytes_per_line, unit_m).map_err(
                    |message| CameraError::Capture {
                        camera: self.device.clone(),
                        message,
                    },
                )?;
            return Ok(RgbdFrame {
                camera: self.spec.name.clone(),
                stamp_ns,
                width: w,
                height: h,
                color: Vec::new(),
                depth_mm,
                body_id: Vec::new(),
            });
        }
        let color = if self.pixelformat == PIX_MJPEG {
            let img = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
                .map_err(|e| CameraError::Capture {
                    camera: self.device.clone(),
                    message: format!("MJPEG frame: {e}"),
                })?
                .to_rgb8();
            if img.dimensions() != (w, h) {
                return Err(CameraError::Capture {
                    camera: self.device.clone(),
                    message: format!("frame is {:?}, expected {w}×{h}", img.dimensions()),
                });
            }
            img.into_raw()
        } else {
            if data.len() < 2 * n {
                return Err(CameraError::Capture {
                    camera: self.device.clone(),
                    message: format!("short YUYV frame: {} bytes", data.len()),
                });
            }
            yuyv_to_rgb(&data[..2 * n])
        };
        Ok(RgbdFrame {
            camera: self.spec.name.clone(),
            stamp_ns,
            width: w,
            height: h,
            color,
            depth_mm: vec![DEPTH_INVALID; n],
            body_id: Vec::new(),
        })
    }
}

/// YUYV 4:2:2 (BT.601, limited range) → RGB8.
pub fn yuyv_to_rgb(yuyv: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(yuyv.len() / 2 * 3);
    for q in yuyv.chunks_exact(4) {
        let (u, v) = (q[1] as f32 - 128.0, q[3] as f32 - 128.0);
        for y in [q[0], q[2]] {
            let c = 1.164 * (y as f32 - 16.0);
            let px = [c + 1.596 * v, c - 0.392 * u - 0.813 * v, c + 2.017 * u];
            out.extend(px.map(|x| x.round().clamp(0.0, 255.0) as u8));
        }
    }
    out
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Camera for V4l2Camera {
    fn name(&self) -> &str {
        &self.spec.name
    }
    fn spec(&self) -> CameraSpec {
        self.spec.clone()
    }
    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        let mut pfd = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: poll on one valid pollfd.
        let r = unsafe { libc::poll(&mut pfd, 1, 2000) };
        if r < 0 {
            return Err(os_err(&self.device, "poll"));
        }
        if r == 0 {
            return Err(CameraError::Capture {
                camera: self.device.clone(),
                message: "no frame within 2 s".into(),
            });
        }
        let mut b = self.empty_buffer(0);
        if xioctl(self.fd, DQBUF, &mut b) < 0 {
            return Err(os_err(&self.device, "VIDIOC_DQBUF"));
        }
        // The driver stamps buffers with CLOCK_MONOTONIC: map its age onto our clock.
        let captured =
            b.timestamp.tv_sec as u64 * 1_000_000_000 + b.timestamp.tv_usec as u64 * 1000;
        let age = monotonic_ns().saturating_sub(captured);
        let stamp = self.clock.now_ns().saturating_sub(age);
        let (ptr, len) = self.maps[b.index as usize];
        let used = (b.bytesused as usize).min(len);
        // SAFETY: the buffer is dequeued (owned by us) until it is queued again below.
        let data = unsafe { std::slice::from_raw_parts(ptr as *const u8, used) };
        let frame = self.decode(data, stamp);
        if xioctl(self.fd, QBUF, &mut b) < 0 {
            return Err(os_err(&self.device, "VIDIOC_QBUF"));
        }
        frame.map(Some)
    }
}

impl Drop for V4l2Camera {
    fn drop(&mut self) {
        if self.streaming {
            let mut kind = BUF_TYPE_VIDEO_CAPTURE as i32;
            let _ = xioctl(self.fd, STREAMOFF, &mut kind);
        }
        for &(ptr, len) in &self.maps {
            // SAFETY: unmapping what setup mapped.
            unsafe { libc::munmap(ptr, len) };
        }
        // SAFETY: closing our own descriptor.
        unsafe { libc::close(self.fd) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn structs_match_the_kernel_abi() {
        use std::mem::size_of;
        assert_eq!(size_of::<Capability>(), 104);
        assert_eq!(size_of::<Format>(), 208);
        assert_eq!(size_of::<RequestBuffers>(), 20);
        assert_eq!(size_of::<Buffer>(), 88);
        assert_eq!(size_of::<StreamParm>(), 204);
        assert_eq!(QUERYCAP, 0x8068_5600);
        assert_eq!(S_FMT, 0xc0d0_5605);
        assert_eq!(DQBUF, 0xc058_5611);
        assert_eq!(STREAMON, 0x4004_5612);
    }

    #[test]
    fn yuyv_grey_and_red() {
        // Y=126 with neutral chroma is mid grey; (Y 81, U 90, V 240) is BT.601 red.
        assert_eq!(
            yuyv_to_rgb(&[126, 128, 126, 128]),
            [128, 128, 128, 128, 128, 128]
        );
        let red = yuyv_to_rgb(&[81, 90, 81, 240]);
        assert!(red[0] > 250 && red[1] < 5 && red[2] < 5, "{red:?}");
    }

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
