//! The Debug screen's background work: opening a source (a simulated rollout, an episode),
//! loading a policy, reading the current frame, and taking in what they return.

use super::DebugScreen;
use crate::frames::sim::SimRollout;
use crate::frames::{Annotator, FrameSource, Query, compare_checkpoint};
use crate::jobs::Job;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long a UI pass waits for the frame it asked for before drawing without it (it is then
/// shown by a later pass).
const FRAME_WAIT: Duration = Duration::from_millis(40);

impl DebugScreen {
    /// Starts a simulated rollout of the chosen task and seed as the source.
    pub fn run_sim(&mut self) {
        let (station, task, seed) = (self.station.clone(), self.sim_task, self.sim_seed);
        self.opening_episode = None;
        self.start_open(
            format!("running the {} expert (seed {seed})", task.name()),
            move |p| Ok(Box::new(SimRollout::run(&station, task, seed, p)) as Box<dyn FrameSource>),
        );
    }

    /// Opens the typed episode file with the episode loader.
    pub fn open_episode(&mut self) {
        let Some(open) = self.loaders.open_episode.clone() else {
            return;
        };
        let path = PathBuf::from(self.episode_path.trim());
        self.opening_episode = Some(path.clone());
        self.start_open(format!("opening {}", path.display()), move |_| open(&path));
    }

    fn start_open(
        &mut self,
        label: String,
        work: impl FnOnce(&crate::jobs::Progress) -> Result<Box<dyn FrameSource>, String>
        + Send
        + 'static,
    ) {
        self.error = None;
        self.playing = false;
        self.open_job = Some(Job::spawn(label, work));
    }

    /// Loads the typed checkpoint with the policy loader.
    pub fn load_policy(&mut self) {
        let path = self.checkpoint_path.trim().to_string();
        self.loading_checkpoint = (!path.is_empty()).then(|| PathBuf::from(&path));
        self.policy_job = self.spawn_load(&path);
    }

    /// Loads the typed second checkpoint, whose prediction is drawn beside the first's on
    /// every frame.
    pub fn load_second_policy(&mut self) {
        self.second_job = self.spawn_load(&self.second_checkpoint_path.clone());
    }

    /// Queries the policy on every frame of the source (every `len / 100`-th of a long one)
    /// in the background, plotting each query's action error along the timeline.
    pub fn sweep_errors(&mut self) {
        if self.busy() {
            return;
        }
        let Some(mut loaded) = self.loaded.take() else {
            return;
        };
        let (len, seed) = (self.len, self.policy_seed);
        let stride = len.div_ceil(100).max(1);
        self.error = None;
        self.sweep_job = Some(Job::spawn(
            format!("querying every {stride}th of {len} frames"),
            move |p| {
                let frames: Vec<usize> = (0..len).step_by(stride).collect();
                p.set_total(frames.len() as u64);
                let (mut errors, mut stopped) = (Vec::new(), None);
                for (k, i) in frames.into_iter().enumerate() {
                    let Some(policy) = loaded.policy.as_mut() else {
                        stopped = Some("load a checkpoint first".to_string());
                        break;
                    };
                    let result = loaded
                        .source
                        .frame(i)
                        .and_then(|mut f| policy.annotate(&mut f, &Query::seed(seed)).map(|_| f));
                    match result {
                        Ok(f) => {
                            if let Some(e) = f.action_error {
                                errors.push((i, e.translation_m * 1e3));
                            }
                        }
                        Err(e) => {
                            stopped = Some(format!("frame {i}: {e}"));
                            break;
                        }
                    }
                    p.set_done(k as u64 + 1);
                }
                (Some(loaded), errors, stopped)
            },
        ));
    }

    /// Stops comparing with a second checkpoint.
    pub fn drop_second_policy(&mut self) {
        self.second_job = None;
        self.second_name = None;
        self.pending_second = Some(None);
        self.shown = None;
    }

    fn spawn_load(&mut self, path: &str) -> Option<Job<Result<Box<dyn Annotator>, String>>> {
        let load = self.loaders.load_policy.clone()?;
        self.error = None;
        let path = PathBuf::from(path.trim());
        Some(Job::spawn(
            format!("loading {}", path.display()),
            move |_| load(&path),
        ))
    }

    pub(super) fn poll_jobs(&mut self) {
        if let Some(r) = self
            .open_job
            .as_ref()
            .and_then(|j| j.poll(|| Err("the loader crashed".into())))
        {
            self.open_job = None;
            let opened = self.opening_episode.take();
            match r {
                Ok(source) if source.is_empty() => {
                    self.error = Some(format!("{} has no frames", source.describe()));
                }
                Ok(source) => {
                    // A frame job still running holds the old source: its result is dropped.
                    self.attach(source, false);
                    self.view.camera.reset();
                    if let Some(p) = &opened
                        && let Err(e) = self.recent.opened_episode(p)
                    {
                        self.status = Some(format!("the recent list was not saved: {e}"));
                    }
                }
                Err(e) => self.error = Some(e),
            }
        }
        if let Some(r) = self
            .policy_job
            .as_ref()
            .and_then(|j| j.poll(|| Err("the loader crashed".into())))
        {
            self.policy_job = None;
            match r {
                Ok(p) => {
                    self.policy_name = Some(p.describe());
                    self.pending_policy = Some(p);
                    self.shown = None;
                    self.errors.clear();
                    if let Some(p) = self.loading_checkpoint.take()
                        && let Err(e) = self.recent.opened_checkpoint(&p)
                    {
                        self.status = Some(format!("the recent list was not saved: {e}"));
                    }
                }
                Err(e) => self.error = Some(e),
            }
        }
        if let Some((loaded, errors, stopped)) = self
            .sweep_job
            .as_ref()
            .and_then(|j| j.poll(|| (None, Vec::new(), Some("the sweep crashed".into()))))
        {
            self.sweep_job = None;
            self.loaded = loaded;
            self.errors.extend(errors);
            if stopped.is_some() {
                self.error = stopped;
            }
        }
        if let Some(r) = self
            .second_job
            .as_ref()
            .and_then(|j| j.poll(|| Err("the loader crashed".into())))
        {
            self.second_job = None;
            match r {
                Ok(p) => {
                    let path = self.second_checkpoint_path.trim();
                    self.second_name = Some(if path.is_empty() {
                        format!("built-in {}", p.describe())
                    } else {
                        path.to_string()
                    });
                    self.pending_second = Some(Some(p));
                    self.shown = None;
                }
                Err(e) => self.error = Some(e),
            }
        }
        self.attach_pending();
        self.take_frame(Duration::ZERO);
    }

    /// A policy loaded (or a second one dropped) while a frame job held the source is attached
    /// once the source is back.
    fn attach_pending(&mut self) {
        if let Some(l) = &mut self.loaded {
            if self.pending_policy.is_some() {
                l.policy = self.pending_policy.take();
            }
            if let Some(second) = self.pending_second.take() {
                l.second = second;
            }
        }
    }

    /// Installs the frame job's result when it is there, waiting at most `wait` for it.
    pub(super) fn take_frame(&mut self, wait: Duration) {
        if let Some((loaded, index, result, ms)) = self.frame_job.as_ref().and_then(|j| {
            j.poll_within(wait, || {
                (None, 0, Err("reading the frame crashed".into()), 0.0)
            })
        }) {
            self.frame_job = None;
            self.loaded = loaded;
            self.frame_ms = ms;
            match result {
                Ok(f) => {
                    if self.live {
                        self.status = None;
                    }
                    if let Some(e) = &f.action_error
                        && f.prediction.is_some()
                    {
                        self.errors.insert(index, e.translation_m * 1e3);
                    }
                    self.frame = Some(Arc::new(f));
                    self.shown = Some(index);
                    self.panels.clear();
                    self.scene_layers = None;
                }
                Err(e) if self.live => {
                    self.status = Some(e);
                    self.shown = Some(index);
                }
                Err(e) => {
                    self.error = Some(format!("frame {index}: {e}"));
                    self.shown = Some(index);
                    self.playing = false;
                }
            }
            // The seed, samples or instruction changed while the job ran: ask again.
            if self.asked.as_ref() != Some(&self.query()) {
                self.shown = None;
            }
        }
    }

    /// What the policy is asked on each frame now.
    fn query(&self) -> Query {
        Query {
            seed: self.policy_seed,
            samples: self.policy_samples,
            other_instruction: self.compared_instruction.clone(),
        }
    }

    pub(super) fn request_frame(&mut self) {
        if self.frame_job.is_some() || self.shown == Some(self.index) {
            return;
        }
        self.attach_pending();
        let Some(mut loaded) = self.loaded.take() else {
            return;
        };
        let index = self.index;
        let read_only = loaded.policy.is_none() && loaded.second.is_none();
        let query = self.query();
        self.asked = Some(query.clone());
        let second_label = self.second_name.clone().unwrap_or_default();
        self.frame_job = Some(Job::spawn(format!("frame {index}"), move |_| {
            let t = Instant::now();
            let mut result = loaded.source.frame(index);
            if let (Ok(f), Some(p)) = (&mut result, &mut loaded.policy)
                && let Err(e) = p.annotate(f, &query)
            {
                result = Err(format!("policy: {e}"));
            }
            if let (Ok(f), Some(second)) = (&mut result, &mut loaded.second)
                && let Err(e) = compare_checkpoint(second.as_mut(), &second_label, f, query.seed)
            {
                result = Err(format!("second checkpoint: {e}"));
            }
            (Some(loaded), index, result, t.elapsed().as_secs_f64() * 1e3)
        }));
        // A frame read without a policy is quick: shown in this pass instead of the next, it
        // halves the UI frames a scrubbed step costs. A policy's query is left to run.
        if read_only {
            self.take_frame(FRAME_WAIT);
        }
    }
}
