//! One RGB-D camera from two streams: a colour node and a depth node of the same device (a
//! RealSense over UVC shows up as two V4L2 nodes). Each colour frame is paired with the depth
//! frame nearest in capture time ([`FramePairer`], within half a frame period), and that
//! depth is registered to the colour camera ([`DepthRegistration`]), so every frame handed on
//! is a registered RGB-D image. Colour frames without a partner are dropped and counted, as
//! are depth frames no colour frame took.

use super::depth::{FramePairer, PairingStats};
use super::registration::DepthRegistration;
use super::{Camera, CameraError};
use crate::episode::CameraSpec;
use crate::station::frame::RgbdFrame;

/// A colour stream and a depth stream made one registered RGB-D camera.
pub struct RgbdPair {
    color: Box<dyn Camera>,
    depth: Box<dyn Camera>,
    pairer: FramePairer<Vec<u16>>,
    registration: DepthRegistration,
}

impl RgbdPair {
    /// Pairs `color` (its spec names the camera) with `depth`, both at `fps`, registering with
    /// `registration` (whose colour intrinsics must be the colour stream's).
    pub fn new(
        color: Box<dyn Camera>,
        depth: Box<dyn Camera>,
        registration: DepthRegistration,
        fps: f64,
    ) -> Result<Self, CameraError> {
        let spec = color.spec();
        let err = |message: String| CameraError::Capture {
            camera: spec.name.clone(),
            message,
        };
        if spec.intrinsics != registration.color {
            return Err(err(
                "the registration's colour intrinsics are not the colour stream's".into(),
            ));
        }
        let d = depth.spec().intrinsics;
        if (d.width, d.height) != (registration.depth.width, registration.depth.height) {
            return Err(err(format!(
                "the depth stream is {}×{}, the depth sensor's calibration {}×{}",
                d.width, d.height, registration.depth.width, registration.depth.height
            )));
        }
        Ok(Self {
            color,
            depth,
            pairer: FramePairer::new(fps),
            registration,
        })
    }

    /// Frames paired and dropped so far.
    pub fn pairing(&self) -> PairingStats {
        self.pairer.stats()
    }
}

impl Camera for RgbdPair {
    fn name(&self) -> &str {
        self.color.name()
    }

    fn spec(&self) -> CameraSpec {
        self.color.spec()
    }

    fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        loop {
            let Some(mut frame) = self.color.capture()? else {
                return Ok(None);
            };
            while !self.pairer.ready(frame.stamp_ns) {
                let Some(d) = self.depth.capture()? else {
                    return Ok(None);
                };
                self.pairer.push_depth(d.stamp_ns, d.depth_mm);
            }
            if let Some(depth_mm) = self.pairer.pair(frame.stamp_ns) {
                frame.depth_mm = self.registration.register(&depth_mm).map_err(|message| {
                    CameraError::Capture {
                        camera: frame.camera.clone(),
                        message,
                    }
                })?;
                return Ok(Some(frame));
            }
        }
    }

    fn unpaired(&self) -> u64 {
        let s = self.pairer.stats();
        s.unpaired_color + s.unpaired_depth
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::station::frame::DEPTH_INVALID;
    use crate::station::pinhole::CameraIntrinsics;
    use nalgebra::Isometry3;
    use std::collections::VecDeque;

    fn intrinsics(width: u32, height: u32) -> CameraIntrinsics {
        CameraIntrinsics::centred(width, height, 50.0, 0.1, 4.0)
    }

    /// A stream of prepared frames.
    struct Scripted {
        spec: CameraSpec,
        frames: VecDeque<RgbdFrame>,
    }

    impl Camera for Scripted {
        fn name(&self) -> &str {
            &self.spec.name
        }
        fn spec(&self) -> CameraSpec {
            self.spec.clone()
        }
        fn capture(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
            Ok(self.frames.pop_front())
        }
    }

    fn stream(k: CameraIntrinsics, frames: Vec<(u64, u8, u16)>) -> Box<dyn Camera> {
        let n = k.pixel_count();
        Box::new(Scripted {
            spec: CameraSpec {
                name: "wrist".into(),
                intrinsics: k,
                body_id: false,
            },
            frames: frames
                .into_iter()
                .map(|(ms, c, d)| RgbdFrame {
                    camera: "wrist".into(),
                    stamp_ns: ms * 1_000_000,
                    width: k.width,
                    height: k.height,
                    color: vec![c; 3 * n],
                    depth_mm: vec![d; n],
                    body_id: Vec::new(),
                })
                .collect(),
        })
    }

    #[test]
    fn colour_frames_come_out_with_their_nearest_registered_depth() {
        let k = intrinsics(8, 6);
        // Colour at 30 fps; depth 4 ms later, its third frame lost, then a long gap.
        let color = stream(
            k,
            vec![
                (0, 10, 0),
                (33, 11, 0),
                (67, 12, 0),
                (100, 13, 0),
                (133, 14, 0),
            ],
        );
        let depth = stream(
            k,
            vec![(4, 0, 1000), (37, 0, 1001), (104, 0, 1003), (137, 0, 1004)],
        );
        let registration = DepthRegistration {
            depth: k,
            color: k,
            t_color_depth: Isometry3::identity(),
        };
        let mut cam = RgbdPair::new(color, depth, registration, 30.0).unwrap();
        let mut got = Vec::new();
        while let Some(f) = cam.capture().unwrap() {
            assert_eq!(f.depth_mm.len(), k.pixel_count());
            assert!(
                f.depth_mm
                    .iter()
                    .all(|&d| d == f.depth_mm[0] && d != DEPTH_INVALID)
            );
            got.push((f.color[0], f.depth_mm[0]));
        }
        // Colour frame 12 (67 ms) has no depth within 16.7 ms: dropped.
        assert_eq!(got, [(10, 1000), (11, 1001), (13, 1003), (14, 1004)]);
        let s = cam.pairing();
        assert_eq!((s.paired, s.unpaired_color, s.unpaired_depth), (4, 1, 0));
        assert_eq!(cam.unpaired(), 1);
    }

    #[test]
    fn a_depth_stream_of_another_size_is_refused() {
        let k = intrinsics(8, 6);
        let registration = DepthRegistration {
            depth: k,
            color: k,
            t_color_depth: Isometry3::identity(),
        };
        let e = RgbdPair::new(
            stream(k, vec![]),
            stream(intrinsics(4, 3), vec![]),
            registration,
            30.0,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(
            e.contains("wrist") && e.contains("4×3") && e.contains("8×6"),
            "{e}"
        );
    }
}
