//! Capturing from a streaming [`V4l2Camera`]: waiting for a buffer, stamping it with its
//! capture time on the recorder's clock, decoding it and queueing it again; and stopping the
//! stream and unmapping the buffers when the camera is dropped.

use super::v4l2_abi::{BUF_TYPE_VIDEO_CAPTURE, DQBUF, QBUF, STREAMOFF, os_err, xioctl};
use super::v4l2_device::V4l2Camera;
use super::{Camera, CameraError};
use crate::episode::CameraSpec;
use crate::station::frame::RgbdFrame;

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
