//! Long work off the UI thread: a job runs on its own thread, reports progress, and the UI
//! polls it every frame.

use crossbeam_channel::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Progress of a job: `done` of `total` units (0 total = unknown).
#[derive(Default)]
pub struct Progress {
    done: AtomicU64,
    total: AtomicU64,
}

impl Progress {
    /// Sets the amount of work.
    pub fn set_total(&self, total: u64) {
        self.total.store(total, Ordering::Relaxed);
    }

    /// Sets how much is done.
    pub fn set_done(&self, done: u64) {
        self.done.store(done, Ordering::Relaxed);
    }

    /// Fraction done in `[0, 1]`, `None` while the total is unknown.
    pub fn fraction(&self) -> Option<f32> {
        let total = self.total.load(Ordering::Relaxed);
        (total > 0).then(|| (self.done.load(Ordering::Relaxed) as f32 / total as f32).min(1.0))
    }
}

/// A running job producing a `T`.
pub struct Job<T> {
    /// What it does, for the progress indicator.
    pub label: String,
    pub progress: Arc<Progress>,
    rx: Receiver<T>,
}

impl<T: Send + 'static> Job<T> {
    /// Starts `work` on a new thread.
    pub fn spawn(
        label: impl Into<String>,
        work: impl FnOnce(&Progress) -> T + Send + 'static,
    ) -> Self {
        let progress = Arc::new(Progress::default());
        let (tx, rx) = crossbeam_channel::bounded(1);
        let p = progress.clone();
        std::thread::spawn(move || {
            let _ = tx.send(work(&p));
        });
        Self {
            label: label.into(),
            progress,
            rx,
        }
    }

    /// The result once it is there; a job whose thread died gives `on_panic`.
    pub fn poll(&self, on_panic: impl FnOnce() -> T) -> Option<T> {
        match self.rx.try_recv() {
            Ok(v) => Some(v),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => Some(on_panic()),
        }
    }

    /// The result once it is there, waiting at most `wait` for it; a job whose thread died
    /// gives `on_panic`.
    pub fn poll_within(&self, wait: Duration, on_panic: impl FnOnce() -> T) -> Option<T> {
        if wait.is_zero() {
            return self.poll(on_panic);
        }
        match self.rx.recv_timeout(wait) {
            Ok(v) => Some(v),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(on_panic()),
        }
    }

    /// Blocks until the result is there; a job whose thread died gives `None`.
    pub fn wait(self) -> Option<T> {
        self.rx.recv().ok()
    }

    /// A progress bar (or spinner while the total is unknown) with the label.
    pub fn show(&self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| match self.progress.fraction() {
            Some(f) => {
                ui.add(
                    egui::ProgressBar::new(f)
                        .desired_width(160.0)
                        .show_percentage(),
                );
                ui.label(&self.label);
            }
            None => {
                ui.spinner();
                ui.label(&self.label);
            }
        });
    }
}
