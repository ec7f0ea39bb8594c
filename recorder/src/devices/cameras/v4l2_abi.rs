//! The kernel's V4L2 interface as the cameras use it: the `videodev2.h` structs and ioctl
//! numbers (64-bit Linux ABI, sizes pinned by the tests), the pixel formats a colour node
//! streams, and the ioctl call itself — with libc, no bindgen, no libclang.

use std::os::raw::{c_ulong, c_void};

use super::CameraError;

pub(super) const fn fourcc(s: &[u8; 4]) -> u32 {
    (s[0] as u32) | (s[1] as u32) << 8 | (s[2] as u32) << 16 | (s[3] as u32) << 24
}
/// `V4L2_PIX_FMT_MJPEG`.
pub const PIX_MJPEG: u32 = fourcc(b"MJPG");
/// `V4L2_PIX_FMT_YUYV`.
pub const PIX_YUYV: u32 = fourcc(b"YUYV");

pub(super) const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
pub(super) const MEMORY_MMAP: u32 = 1;
pub(super) const FIELD_ANY: u32 = 0;
pub(super) const CAP_VIDEO_CAPTURE: u32 = 0x1;
pub(super) const CAP_STREAMING: u32 = 0x0400_0000;
pub(super) const CAP_DEVICE_CAPS: u32 = 0x8000_0000;
pub(super) const BUFFERS: u32 = 4;

#[repr(C)]
pub(super) struct Capability {
    pub(super) driver: [u8; 16],
    pub(super) card: [u8; 32],
    pub(super) bus_info: [u8; 32],
    pub(super) version: u32,
    pub(super) capabilities: u32,
    pub(super) device_caps: u32,
    pub(super) reserved: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
pub(super) struct PixFormat {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) pixelformat: u32,
    pub(super) field: u32,
    pub(super) bytesperline: u32,
    pub(super) sizeimage: u32,
    pub(super) colorspace: u32,
    pub(super) private: u32,
    pub(super) flags: u32,
    pub(super) ycbcr_enc: u32,
    pub(super) quantization: u32,
    pub(super) xfer_func: u32,
}

/// `struct v4l2_format`: the union is 200 bytes and 8-aligned (it holds pointers).
#[repr(C)]
pub(super) struct Format {
    pub(super) kind: u32,
    pub(super) fmt: FormatUnion,
}

#[repr(C)]
pub(super) union FormatUnion {
    pub(super) pix: PixFormat,
    pub(super) raw: [u8; 200],
    pub(super) _align: [u64; 25],
}

#[repr(C)]
pub(super) struct RequestBuffers {
    pub(super) count: u32,
    pub(super) kind: u32,
    pub(super) memory: u32,
    pub(super) capabilities: u32,
    pub(super) flags: u8,
    pub(super) reserved: [u8; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
pub(super) struct Timecode {
    pub(super) kind: u32,
    pub(super) flags: u32,
    pub(super) frames: u8,
    pub(super) seconds: u8,
    pub(super) minutes: u8,
    pub(super) hours: u8,
    pub(super) userbits: [u8; 4],
}

#[repr(C)]
#[derive(Clone, Copy)]
pub(super) union BufferM {
    pub(super) offset: u32,
    pub(super) userptr: c_ulong,
    pub(super) fd: i32,
}

#[repr(C)]
#[derive(Clone, Copy)]
pub(super) struct Buffer {
    pub(super) index: u32,
    pub(super) kind: u32,
    pub(super) bytesused: u32,
    pub(super) flags: u32,
    pub(super) field: u32,
    pub(super) timestamp: libc::timeval,
    pub(super) timecode: Timecode,
    pub(super) sequence: u32,
    pub(super) memory: u32,
    pub(super) m: BufferM,
    pub(super) length: u32,
    pub(super) reserved2: u32,
    pub(super) request_fd: i32,
}

#[repr(C)]
#[derive(Clone, Copy)]
pub(super) struct CaptureParm {
    pub(super) capability: u32,
    pub(super) capturemode: u32,
    pub(super) timeperframe: [u32; 2],
    pub(super) extendedmode: u32,
    pub(super) readbuffers: u32,
    pub(super) reserved: [u32; 4],
}

#[repr(C)]
pub(super) struct StreamParm {
    pub(super) kind: u32,
    pub(super) parm: StreamParmUnion,
}

#[repr(C)]
pub(super) union StreamParmUnion {
    pub(super) capture: CaptureParm,
    pub(super) raw: [u8; 200],
}

pub(super) const fn ioc(dir: u32, nr: u32, size: usize) -> c_ulong {
    ((dir << 30) | ((size as u32) << 16) | ((b'V' as u32) << 8) | nr) as c_ulong
}
pub(super) const READ: u32 = 2;
pub(super) const WRITE: u32 = 1;
pub(super) const QUERYCAP: c_ulong = ioc(READ, 0, std::mem::size_of::<Capability>());
pub(super) const S_FMT: c_ulong = ioc(READ | WRITE, 5, std::mem::size_of::<Format>());
pub(super) const REQBUFS: c_ulong = ioc(READ | WRITE, 8, std::mem::size_of::<RequestBuffers>());
pub(super) const QUERYBUF: c_ulong = ioc(READ | WRITE, 9, std::mem::size_of::<Buffer>());
pub(super) const QBUF: c_ulong = ioc(READ | WRITE, 15, std::mem::size_of::<Buffer>());
pub(super) const DQBUF: c_ulong = ioc(READ | WRITE, 17, std::mem::size_of::<Buffer>());
pub(super) const STREAMON: c_ulong = ioc(WRITE, 18, std::mem::size_of::<i32>());
pub(super) const STREAMOFF: c_ulong = ioc(WRITE, 19, std::mem::size_of::<i32>());
pub(super) const S_PARM: c_ulong = ioc(READ | WRITE, 22, std::mem::size_of::<StreamParm>());

/// Kernel structs for which all-zero bytes are a valid value.
///
/// # Safety
/// Implement only for `repr(C)` plain data: integers, arrays and unions of such, and
/// `timeval`; no references, no `NonZero*`, no enums, no pointers that are dereferenced.
pub(super) unsafe trait Zeroable: Sized {}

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
pub(super) fn zeroed<T: Zeroable>() -> T {
    // SAFETY: `T: Zeroable` promises all-zero bytes are a valid `T`.
    unsafe { std::mem::zeroed() }
}

pub(super) fn os_err(device: &str, what: &str) -> CameraError {
    CameraError::Capture {
        camera: device.to_string(),
        message: format!("{what}: {}", std::io::Error::last_os_error()),
    }
}

pub(super) fn xioctl<T>(fd: i32, req: c_ulong, arg: &mut T) -> i32 {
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
}
