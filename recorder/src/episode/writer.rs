//! `EpisodeWriter`: records one episode into one MCAP file on background threads.
//!
//! The control loop hands over ticks, frames and transforms with non-blocking calls; a pool of
//! encoder threads turns them into protobuf messages (JPEG encoding included) and one writer
//! thread appends them to zstd chunks, closing a chunk at least every
//! [`WriterOptions::chunk_interval`] so that a crash loses at most that much.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Sender, TrySendError, bounded};
use mcap::WriteOptions;

use super::error::EpisodeError;
use super::health::Health;
use super::mcap_file::{EpisodeAttachment, write_attachments, write_episode_meta};
use super::messages::{BodyPose, Transform};
use super::meta::{EpisodeMeta, EpisodeStatus};
use super::pipeline::{Job, Out, WriteResult, encode_loop, register_channels, write_loop};
use super::tick::Tick;
use crate::station::frame::RgbdFrame;

/// Tuning of an [`EpisodeWriter`].
#[derive(Clone, Debug)]
pub struct WriterOptions {
    /// JPEG quality of the colour images, 1–100.
    pub jpeg_quality: u8,
    /// Items (ticks, frames, transforms) the control loop may queue ahead of the encoders;
    /// beyond that they are dropped and counted.
    pub queue_capacity: usize,
    /// Encoder threads (JPEG encoding, protobuf serialisation).
    pub encoder_threads: usize,
    /// Longest time a chunk stays open: what a crash may lose.
    pub chunk_interval: Duration,
    /// Uncompressed chunk size in bytes after which a chunk is closed early.
    pub chunk_size: u64,
    /// zstd level of the chunks.
    pub zstd_level: u32,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            jpeg_quality: super::jpeg::RECORDED_JPEG_QUALITY,
            queue_capacity: 64,
            encoder_threads: 2,
            chunk_interval: Duration::from_millis(500),
            chunk_size: 8 << 20,
            zstd_level: 1,
        }
    }
}

/// What [`EpisodeWriter::finish`] reports.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    /// The episode file.
    pub path: PathBuf,
    /// The final `geomvla.episode` record.
    pub meta: EpisodeMeta,
    /// Messages written.
    pub messages: u64,
    /// Size of the file in bytes.
    pub bytes: u64,
    /// Time between the first and the last message, seconds.
    pub duration_s: f64,
}

/// Records one episode. Create with [`EpisodeWriter::create`], feed with the `record_*`
/// methods from the control loop (they never block), close with [`EpisodeWriter::finish`].
/// Dropping it without `finish` still closes the file properly (status `recording`).
pub struct EpisodeWriter {
    path: PathBuf,
    meta: EpisodeMeta,
    jobs: Option<Sender<Job>>,
    encoders: Vec<JoinHandle<()>>,
    out: Option<Sender<Out>>,
    writer: Option<JoinHandle<WriteResult>>,
    cameras: HashMap<String, usize>,
    tick_stamps: Vec<u64>,
    camera_stamps: BTreeMap<String, Vec<u64>>,
    /// Per camera, its running unpaired-frame count when first noted in this episode and
    /// when last noted.
    unpaired: BTreeMap<String, (u64, u64)>,
    dropped: u64,
}

impl EpisodeWriter {
    /// Creates `path` and writes the header, schemas, channels, the attachments and a first
    /// `geomvla.episode` record (status `recording`), then starts the encoder and writer
    /// threads.
    pub fn create(
        path: &Path,
        meta: EpisodeMeta,
        attachments: &[EpisodeAttachment],
        options: WriterOptions,
    ) -> Result<Self, EpisodeError> {
        let invalid = |message: String| EpisodeError::Invalid {
            path: path.to_path_buf(),
            message,
        };
        if meta.arms.is_empty() {
            return Err(invalid("episode has no arms".into()));
        }
        if options.queue_capacity == 0 || options.encoder_threads == 0 {
            return Err(invalid(
                "queue_capacity and encoder_threads must be > 0".into(),
            ));
        }
        let mut meta = meta;
        meta.status = EpisodeStatus::Recording;
        meta.success = None;
        meta.health = None;

        // Never over an existing file (an earlier episode, or one a crash left unindexed).
        let file = File::create_new(path).map_err(|e| EpisodeError::io(path, e))?;
        let mcap_err = |e| EpisodeError::mcap(path, e);
        let mut w = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.zstd_level)
            .chunk_size(Some(options.chunk_size))
            // Chunks are built in memory and written whole: a crash leaves no half chunk.
            .disable_seeking(true)
            .library(format!("geomvla-recorder {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err)?;

        let channels = register_channels(&mut w, &meta).map_err(mcap_err)?;
        write_attachments(&mut w, attachments, path)?;
        write_episode_meta(&mut w, &meta, path)?;
        w.flush().map_err(mcap_err)?;

        let channels = Arc::new(channels);
        let (job_tx, job_rx) = bounded::<Job>(options.queue_capacity);
        let (out_tx, out_rx) = bounded::<Out>(options.queue_capacity);
        let shared_meta = Arc::new(meta.clone());
        let encoders = (0..options.encoder_threads)
            .map(|i| {
                let (rx, tx) = (job_rx.clone(), out_tx.clone());
                let (channels, meta) = (channels.clone(), shared_meta.clone());
                let quality = options.jpeg_quality;
                std::thread::Builder::new()
                    .name(format!("episode-encode-{i}"))
                    .spawn(move || encode_loop(rx, tx, &channels, &meta, quality))
                    .map_err(|e| EpisodeError::io(path, e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let interval = options.chunk_interval;
        let wpath = path.to_path_buf();
        let writer = std::thread::Builder::new()
            .name("episode-writer".into())
            .spawn(move || write_loop(w, out_rx, interval, &wpath))
            .map_err(|e| EpisodeError::io(path, e))?;

        Ok(Self {
            path: path.to_path_buf(),
            cameras: meta
                .cameras
                .iter()
                .enumerate()
                .map(|(i, c)| (c.name.clone(), i))
                .collect(),
            camera_stamps: meta
                .cameras
                .iter()
                .map(|c| (c.name.clone(), Vec::new()))
                .collect(),
            meta,
            jobs: Some(job_tx),
            encoders,
            out: Some(out_tx),
            writer: Some(writer),
            tick_stamps: Vec::new(),
            unpaired: BTreeMap::new(),
            dropped: 0,
        })
    }

    /// The episode file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Ticks and frames dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Health measured from what was queued so far.
    pub fn health(&self) -> Health {
        Health {
            camera_unpaired: self
                .unpaired
                .iter()
                .map(|(cam, (first, last))| (cam.clone(), last.saturating_sub(*first)))
                .collect(),
            ..Health::from_stamps(
                &self.tick_stamps,
                self.meta.control_hz,
                &self.camera_stamps,
                self.meta.camera_fps,
                self.dropped,
            )
        }
    }

    /// Notes `camera`'s running count of frames dropped for want of a partner stream
    /// ([`crate::devices::cameras::Camera::unpaired`]); the episode's health reports how far it rose
    /// between the first and the last note. Unknown cameras are ignored.
    pub fn note_unpaired(&mut self, camera: &str, total: u64) {
        if self.cameras.contains_key(camera) {
            self.unpaired
                .entry(camera.to_string())
                .or_insert((total, total))
                .1 = total;
        }
    }

    /// Queues one control tick (joint states, action, end-effector poses of every arm).
    /// Never blocks: returns `Ok(false)` when the queue was full and the tick was dropped.
    pub fn record_tick(&mut self, tick: Tick) -> Result<bool, EpisodeError> {
        if tick.arms.len() != self.meta.arms.len() {
            return Err(self.invalid(format!(
                "tick has {} arms, the episode has {}",
                tick.arms.len(),
                self.meta.arms.len()
            )));
        }
        let stamp = tick.stamp_ns;
        let queued = self.push(Job::Tick(tick))?;
        if queued {
            self.tick_stamps.push(stamp);
        }
        Ok(queued)
    }

    /// Queues one RGB-D frame of a camera of the episode (colour JPEG-encoded off this thread,
    /// depth and body ids lossless). Never blocks: `Ok(false)` when it was dropped.
    pub fn record_frame(&mut self, frame: RgbdFrame) -> Result<bool, EpisodeError> {
        let Some(&index) = self.cameras.get(&frame.camera) else {
            return Err(self.invalid(format!("unknown camera `{}`", frame.camera)));
        };
        let spec = &self.meta.cameras[index];
        let n = frame.width as usize * frame.height as usize;
        if frame.width != spec.intrinsics.width
            || frame.height != spec.intrinsics.height
            || frame.color.len() != 3 * n
            || frame.depth_mm.len() != n
            || !(frame.body_id.is_empty() || frame.body_id.len() == n)
        {
            return Err(self.invalid(format!(
                "frame of `{}` is {}×{} with {} colour bytes, {} depth and {} body-id pixels; \
                 the camera is {}×{}",
                frame.camera,
                frame.width,
                frame.height,
                frame.color.len(),
                frame.depth_mm.len(),
                frame.body_id.len(),
                spec.intrinsics.width,
                spec.intrinsics.height
            )));
        }
        let (camera, stamp) = (frame.camera.clone(), frame.stamp_ns);
        let queued = self.push(Job::Frame(frame))?;
        if queued && let Some(s) = self.camera_stamps.get_mut(&camera) {
            s.push(stamp);
        }
        Ok(queued)
    }

    /// Queues transforms for `/tf`. Never blocks: `Ok(false)` when dropped.
    pub fn record_transforms(
        &mut self,
        stamp_ns: u64,
        transforms: Vec<Transform>,
    ) -> Result<bool, EpisodeError> {
        self.push(Job::Transforms(stamp_ns, transforms))
    }

    /// Queues simulator body poses (`T_frame_body`, frame `frame_id`) for `/sim/body_poses`.
    /// Never blocks: `Ok(false)` when dropped.
    pub fn record_body_poses(
        &mut self,
        stamp_ns: u64,
        frame_id: &str,
        bodies: Vec<BodyPose>,
    ) -> Result<bool, EpisodeError> {
        self.push(Job::Bodies(stamp_ns, frame_id.to_string(), bodies))
    }

    /// Drains the queues, writes the final `geomvla.episode` record with `success` and
    /// `health` (the measured [`EpisodeWriter::health`] when `None`), the summary and the
    /// footer, and closes the file.
    pub fn finish(
        mut self,
        success: bool,
        health: Option<Health>,
    ) -> Result<EpisodeSummary, EpisodeError> {
        let mut meta = self.meta.clone();
        meta.status = EpisodeStatus::Finished;
        meta.success = Some(success);
        meta.health = Some(health.unwrap_or_else(|| self.health()));
        let (messages, bounds) = self.close(Some(meta.clone()))?;
        let bytes = std::fs::metadata(&self.path)
            .map_err(|e| EpisodeError::io(&self.path, e))?
            .len();
        Ok(EpisodeSummary {
            path: self.path.clone(),
            meta,
            messages,
            bytes,
            duration_s: bounds.map_or(0.0, |(a, b)| (b - a) as f64 / 1e9),
        })
    }

    fn invalid(&self, message: String) -> EpisodeError {
        EpisodeError::Invalid {
            path: self.path.clone(),
            message,
        }
    }

    /// Whether the queue has room for another item. A producer that may wait (a simulation
    /// running faster than real time) checks this instead of having items dropped. A closed
    /// or failed writer has room: the next item gets its error rather than a wait.
    pub fn has_room(&self) -> bool {
        self.jobs.as_ref().is_none_or(|j| !j.is_full()) || self.writer_stopped()
    }

    /// Whether the file thread ended before the episode was closed (it failed).
    fn writer_stopped(&self) -> bool {
        self.writer.as_ref().is_none_or(|h| h.is_finished())
    }

    fn push(&mut self, job: Job) -> Result<bool, EpisodeError> {
        if self.jobs.is_some() && self.writer_stopped() {
            // The file thread failed (disk full, I/O error): its result says why.
            let err = self.close(None).err();
            return Err(err.unwrap_or_else(|| self.dead("stopped".into())));
        }
        let Some(jobs) = &self.jobs else {
            return Err(self.dead("already closed".into()));
        };
        match jobs.try_send(job) {
            Ok(()) => Ok(true),
            Err(TrySendError::Full(_)) => {
                self.dropped += 1;
                Ok(false)
            }
            Err(TrySendError::Disconnected(_)) => {
                // The writer failed; report its error.
                let err = self.close(None).err();
                Err(err.unwrap_or_else(|| self.dead("stopped".into())))
            }
        }
    }

    fn dead(&self, message: String) -> EpisodeError {
        EpisodeError::WriterThread {
            path: self.path.clone(),
            message,
        }
    }

    /// Stops the encoders, hands the final record to the writer and joins it.
    fn close(&mut self, final_meta: Option<EpisodeMeta>) -> WriteResult {
        drop(self.jobs.take());
        for e in std::mem::take(&mut self.encoders) {
            if e.join().is_err() {
                return Err(self.dead("an encoder thread panicked".into()));
            }
        }
        if let Some(out) = self.out.take()
            && let Some(meta) = final_meta
        {
            // A failed send means the writer already stopped; its result says why.
            let _ = out.send(Out::Finish(Box::new(meta)));
        }
        match self.writer.take() {
            Some(h) => h
                .join()
                .map_err(|_| self.dead("the writer thread panicked".into()))?,
            None => Err(self.dead("already closed".into())),
        }
    }
}

impl Drop for EpisodeWriter {
    fn drop(&mut self) {
        if self.writer.is_some() {
            // Closes the file with the status `recording` record written at the start.
            let _ = self.close(None);
        }
    }
}
