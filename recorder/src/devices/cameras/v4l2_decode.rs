//! The pixel formats of a V4L2 node decoded into an [`RgbdFrame`]: MJPEG (with `image`) and
//! YUYV 4:2:2 colour, `Z16`/`Y16` depth counts in millimetres.

use super::CameraError;
use super::depth::decode_depth16;
use super::v4l2_abi::PIX_MJPEG;
use super::v4l2_device::{Node, V4l2Camera};
use crate::station::frame::{DEPTH_INVALID, RgbdFrame};

impl V4l2Camera {
    pub(super) fn decode(&self, data: &[u8], stamp_ns: u64) -> Result<RgbdFrame, CameraError> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
