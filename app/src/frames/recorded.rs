//! The viewer's episode reader, policy runner and Rerun logger behind the Debug screen's
//! traits: the same code paths as `geomvla replay`.

use std::path::Path;
use std::sync::{Arc, Mutex};

use geomvla_recorder::station::StationConfig;
use geomvla_viewer::cloud::DEFAULT_CLOUD_STRIDE;
use geomvla_viewer::debug_frame::DebugFrame;
use geomvla_viewer::debug_frame::RECORDED_FUTURE_STEPS;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::rerun_log::{FrameLogOptions, FrameLogger, SinkSpec, blueprint, open_sink};
use geomvla_viewer::runtime::runner::PolicyRunner;

use crate::frames::{Annotator, FrameSource, Query};

/// A recorded episode as a frame source.
pub struct EpisodeFrames(pub EpisodeSource);

impl FrameSource for EpisodeFrames {
    fn describe(&self) -> String {
        let m = self.0.meta();
        format!(
            "{} — {} ({} steps)",
            self.0.path().file_name().map_or_else(
                || self.0.path().display().to_string(),
                |n| { n.to_string_lossy().into_owned() }
            ),
            m.task,
            self.0.len()
        )
    }

    fn len(&self) -> usize {
        self.0.len()
    }

    fn frame(&mut self, index: usize) -> Result<DebugFrame, String> {
        self.0
            .frame(index, DEFAULT_CLOUD_STRIDE, RECORDED_FUTURE_STEPS)
            .map_err(|e| e.to_string())
    }

    fn station(&self) -> Option<&StationConfig> {
        Some(self.0.station())
    }
}

/// Opens an episode file for the Debug screen.
pub fn open_episode(path: &Path) -> Result<Box<dyn FrameSource>, String> {
    EpisodeSource::open(path)
        .map(|s| Box::new(EpisodeFrames(s)) as Box<dyn FrameSource>)
        .map_err(|e| e.to_string())
}

/// A checkpoint as the Debug screen's policy, on `station`'s arm calibration.
pub struct RunnerPolicy {
    runner: PolicyRunner,
    station: StationConfig,
}

impl RunnerPolicy {
    /// Loads a checkpoint directory, or the built-in trained policy for an empty path; errors
    /// name the file and what does not fit.
    pub fn load(dir: &Path, station: &StationConfig) -> Result<Self, String> {
        let dir = (!dir.as_os_str().is_empty()).then_some(dir);
        Ok(Self {
            runner: crate::policy_source::policy_or_builtin(dir).map_err(|e| format!("{e:#}"))?,
            station: station.clone(),
        })
    }
}

impl Annotator for RunnerPolicy {
    fn describe(&self) -> String {
        let c = self.runner.checkpoint();
        format!(
            "`{}`{}",
            c.config.preset,
            if c.trained { "" } else { " (untrained)" }
        )
    }

    fn annotate(&mut self, frame: &mut DebugFrame, query: &Query) -> Result<(), String> {
        let seed = query.seed;
        self.runner
            .annotate(frame, &self.station, seed)
            .map_err(|e| e.to_string())?;
        let seeds: Vec<u64> = (1..query.samples.max(1) as u64).map(|k| seed + k).collect();
        let other = query
            .other_instruction
            .as_deref()
            .map(str::trim)
            .filter(|t| !t.is_empty() && *t != frame.instruction);
        if seeds.is_empty() && other.is_none() {
            frame.alternatives.clear();
            return Ok(());
        }
        self.runner
            .annotate_alternatives(frame, &self.station, &seeds, other.map(|t| (t, seed)))
            .map_err(|e| e.to_string())
    }
}

/// Sends single frames to one Rerun sink, opened on the first send.
pub struct RerunSender {
    sink: SinkSpec,
    open: Mutex<Option<(rerun::RecordingStream, FrameLogger)>>,
}

impl RerunSender {
    /// A sender to `sink` (nothing is opened yet).
    pub fn new(sink: SinkSpec) -> Arc<Self> {
        Arc::new(Self {
            sink,
            open: Mutex::new(None),
        })
    }

    /// Logs `frame`; returns a status line.
    pub fn send(&self, frame: &DebugFrame) -> Result<String, String> {
        let mut g = self
            .open
            .lock()
            .map_err(|_| "Rerun sender poisoned".to_string())?;
        if g.is_none() {
            let cams: Vec<String> = frame.cameras.iter().map(|c| c.name.clone()).collect();
            let arms: Vec<String> = frame.arms.iter().map(|a| a.name.clone()).collect();
            let opened = open_sink(&self.sink, "geomvla-gui", blueprint(&cams, &arms))
                .map_err(|e| e.to_string())?;
            *g = Some((opened.rec, FrameLogger::new(FrameLogOptions::default())));
        }
        let (rec, logger) = g.as_mut().expect("opened above");
        logger.log(rec, frame).map_err(|e| e.to_string())?;
        rec.flush_async().map_err(|e| e.to_string())?;
        Ok(format!(
            "frame {} sent to Rerun ({})",
            frame.frame, self.sink
        ))
    }
}
