//! One camera's video file: H.264 (openh264, constant QP, yuv420p, BT.601 limited range, no
//! B-frames) muxed into MP4 (muxide, 90 kHz timescale) at a constant frame rate.
//! Episodes follow each other in the file; each starts with a key frame, and frame `i` of the
//! file is presented at exactly `i / fps` seconds.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use muxide::api::{Muxer, MuxerBuilder, VideoCodec};
use openh264::OpenH264API;
use openh264::encoder::{
    Complexity, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, QpRange,
    RateControlMode, UsageType, VuiConfig,
};
use openh264::formats::{RgbSliceU8, YUVBuffer};

use super::error::ExportError;

/// The constant quantiser every frame is encoded with (rate control off: no frame is ever
/// skipped, quality does not depend on motion). At 24 the simulated cameras' decoded frames
/// stay above 35 dB PSNR against their source JPEGs.
const QP: u8 = 24;

/// A video file being written.
pub struct VideoStream {
    path: PathBuf,
    width: u32,
    height: u32,
    fps: u32,
    encoder: Encoder,
    muxer: Muxer<BufWriter<File>>,
    yuv: YUVBuffer,
    frames: u64,
    episode_start: bool,
}

impl VideoStream {
    /// Creates `path` for `width`×`height` frames at `fps`.
    pub fn create(path: &Path, width: u32, height: u32, fps: u32) -> Result<Self, ExportError> {
        if width == 0 || height == 0 || width % 2 == 1 || height % 2 == 1 {
            return Err(ExportError::input(
                path,
                format!("{width}×{height} frames: H.264 yuv420p needs even, non-zero sizes"),
            ));
        }
        let config = EncoderConfig::new()
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(RateControlMode::Off)
            .qp(QpRange::new(QP, QP))
            .max_frame_rate(FrameRate::from_hz(fps as f32))
            .skip_frames(false)
            .complexity(Complexity::Low)
            .intra_frame_period(IntraFramePeriod::from_num_frames(0))
            .vui(VuiConfig::bt601())
            .num_threads(1);
        let encoder = Encoder::with_api_config(OpenH264API::from_source(), config)
            .map_err(|e| ExportError::output(path)(format!("H.264 encoder: {e}")))?;
        let file = File::create(path).map_err(ExportError::io(path))?;
        let muxer = MuxerBuilder::new(BufWriter::new(file))
            .video(VideoCodec::H264, width, height, f64::from(fps))
            .build()
            .map_err(|e| ExportError::output(path)(format!("MP4 muxer: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            width,
            height,
            fps,
            encoder,
            muxer,
            yuv: YUVBuffer::new(width as usize, height as usize),
            frames: 0,
            episode_start: true,
        })
    }

    /// Frame size (width, height).
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The presentation time of the next frame, seconds.
    pub fn next_timestamp(&self) -> f64 {
        self.frames as f64 / f64::from(self.fps)
    }

    /// The next frame starts an episode: it is encoded as a key frame (IDR).
    pub fn start_episode(&mut self) {
        self.episode_start = true;
    }

    /// Encodes one RGB8 frame and appends it at `frames / fps`.
    pub fn push_rgb(&mut self, rgb: &[u8]) -> Result<(), ExportError> {
        let (w, h) = (self.width as usize, self.height as usize);
        if rgb.len() != w * h * 3 {
            return Err(ExportError::input(
                &self.path,
                format!(
                    "a frame of {} bytes, expected {w}×{h}×3 (all episodes of a camera need one size)",
                    rgb.len()
                ),
            ));
        }
        self.yuv.read_rgb8(RgbSliceU8::new(rgb, (w, h)));
        if self.episode_start {
            self.encoder.force_intra_frame();
        }
        let bitstream = self
            .encoder
            .encode(&self.yuv)
            .map_err(|e| ExportError::output(&self.path)(format!("H.264 encode: {e}")))?;
        let keyframe = matches!(bitstream.frame_type(), FrameType::IDR);
        if self.episode_start && !keyframe {
            return Err(ExportError::output(&self.path)(
                "the encoder did not start the episode with a key frame".into(),
            ));
        }
        let data = bitstream.to_vec();
        let pts = self.next_timestamp();
        self.muxer
            .write_video(pts, &data, keyframe)
            .map_err(|e| ExportError::output(&self.path)(format!("MP4 mux: {e}")))?;
        self.frames += 1;
        self.episode_start = false;
        Ok(())
    }

    /// Writes the MP4 index, flushes and closes the file.
    pub fn finish(mut self) -> Result<(), ExportError> {
        let fail = |e: String| ExportError::output(&self.path)(e);
        self.muxer
            .finish_in_place()
            .map_err(|e| fail(format!("MP4 finish: {e}")))?;
        let file = self
            .muxer
            .into_writer()
            .into_inner()
            .map_err(|e| fail(format!("flush: {}", e.error())))?;
        file.sync_all().map_err(ExportError::io(&self.path))
    }
}
