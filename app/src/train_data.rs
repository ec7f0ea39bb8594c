//! The samples a run trains or is evaluated on: the sample options a model's configuration
//! asks for, loaded from session folders with the allocator tuned for many large images.

use std::path::PathBuf;

use anyhow::{Result, bail};
use geomvla_model::config::GeomVlaConfig;
use geomvla_model::train::Sample;
use geomvla_viewer::training_samples::{
    ActionSource, SampleOptions, TrackSource, load_samples, session_episodes,
};

/// The sample options a model's configuration asks for.
pub fn sample_options(
    cfg: &GeomVlaConfig,
    frame_stride: usize,
    tracks: TrackSource,
    actions: ActionSource,
) -> SampleOptions {
    SampleOptions {
        views: cfg.views.clone(),
        arms: cfg.action.arms,
        action_horizon: cfg.action.horizon,
        anchor_grid: cfg.trajectory.anchor_grid,
        track_horizon: cfg.trajectory.horizon,
        track_stride: TRACK_STRIDE,
        frame_stride,
        tracks,
        actions,
        patch_grid: Some(cfg.florence2.patch_grid()),
        objects: cfg.privileged_objects > 0,
    }
}

/// Camera frames per future track step: the paper downsamples its videos by three.
pub const TRACK_STRIDE: usize = 3;

/// Loads every sample of `dirs` for `cfg`.
pub fn samples_for(
    cfg: &GeomVlaConfig,
    dirs: &[PathBuf],
    frame_stride: usize,
    tracks: TrackSource,
    actions: ActionSource,
    threads: usize,
) -> Result<Vec<Sample>> {
    if dirs.is_empty() {
        bail!("no training data: give --data SESSION_DIR (a folder of episode_*.mcap files)");
    }
    let episodes = session_episodes(dirs)?;
    let opts = sample_options(cfg, frame_stride, tracks, actions);
    let samples = load_samples(&episodes, &opts, threads)?;
    release_freed_memory();
    // The decoding is done: from here on the buffers are a step's tensors, freed and
    // allocated again every step.
    geomvla_model::allocator::reuse_freed_tensor_memory();
    Ok(samples)
}

/// Allocations of 1 MiB and more (decoded images, activations) get their own mappings,
/// returned to the OS when freed, instead of glibc's sliding threshold that serves them from a
/// heap it keeps. With this and [`release_freed_memory`], a 30-episode `sim` split (1215
/// samples) trained at 5.2 GB resident instead of 8.5 GB.
pub(crate) fn map_large_allocations() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator tuning; it is called before any training thread.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}

/// Hands the heap pages freed after decoding (whole episodes, of which the samples keep a
/// few frames) back to the OS.
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free heap memory; it has no preconditions.
    unsafe {
        libc::malloc_trim(0);
    }
}
