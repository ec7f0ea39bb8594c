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
//!
//! The parts: the kernel interface (`v4l2_abi`), opening a node and negotiating its format
//! and buffers (`v4l2_device`), decoding the pixel formats (`v4l2_decode`), and capturing
//! (`v4l2_capture`, the [`Camera`](super::Camera) implementation).
//!
//! [`DEPTH_INVALID`]: crate::station::frame::DEPTH_INVALID
//! [`Clock`]: crate::clock::Clock

pub use super::v4l2_abi::{PIX_MJPEG, PIX_YUYV};
pub use super::v4l2_decode::yuyv_to_rgb;
pub use super::v4l2_device::V4l2Camera;
