//! A dataset from session folders: the episode files they hold, decoded into samples on
//! background threads.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use geomvla_model::train::Sample;

use super::{SampleOptions, data_error, episode_samples};
use crate::error::ViewerError;

/// The episode files of `dirs`: per folder its `episode_*.mcap` files sorted by name, folders
/// in the order given; a path to a `.mcap` file is taken as it is. A folder that cannot be
/// read or holds no episode is an error naming it.
pub fn session_episodes(dirs: &[PathBuf]) -> Result<Vec<PathBuf>, ViewerError> {
    let mut out = Vec::new();
    for dir in dirs {
        if dir.is_file() && dir.extension().is_some_and(|e| e == "mcap") {
            out.push(dir.clone());
            continue;
        }
        let entries = std::fs::read_dir(dir)
            .map_err(|e| data_error(dir, format!("cannot read the session folder: {e}")))?;
        let mut found: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_episode_file(p))
            .collect();
        if found.is_empty() {
            return Err(data_error(
                dir,
                "no episode files (episode_*.mcap) in this folder".into(),
            ));
        }
        found.sort();
        out.extend(found);
    }
    Ok(out)
}

/// Whether `path` is named like a recorded episode, `episode_*.mcap`.
fn is_episode_file(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with("episode_") && n.ends_with(".mcap"))
}

/// One episode's result, once a worker has decoded it.
type Slot = Mutex<Option<Result<Vec<Sample>, ViewerError>>>;

/// The samples of every episode, in episode order, decoded on `threads` background threads
/// (at least one). The first failing episode in episode order gives the error (it names the
/// file); no new episode is started once one failed.
pub fn load_samples(
    episodes: &[PathBuf],
    opts: &SampleOptions,
    threads: usize,
) -> Result<Vec<Sample>, ViewerError> {
    let results: Vec<Slot> = episodes.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, episodes.len().max(1)) {
            s.spawn(|| {
                while !failed.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(path) = episodes.get(i) else {
                        return;
                    };
                    let r = episode_samples(path, opts);
                    failed.fetch_or(r.is_err(), Ordering::Relaxed);
                    *results[i].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
                }
            });
        }
    });
    let mut samples = Vec::new();
    for (slot, path) in results.into_iter().zip(episodes) {
        match slot.into_inner().unwrap_or_else(|p| p.into_inner()) {
            Some(r) => samples.extend(r?),
            // Episodes are taken in order, so one never taken follows a failed one, whose
            // error was returned above.
            None => return Err(data_error(path, "the episode was not decoded".into())),
        }
    }
    Ok(samples)
}
