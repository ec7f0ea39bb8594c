//! `export`: session directories of MCAP episodes → one LeRobot v3.0 dataset.
//!
//! The dataset is built in a hidden directory beside the output and renamed into place only
//! when every file is written and synced, so an interrupted export never looks like a dataset.
//! With `append`, the existing dataset's files are linked into the new build, the new episodes
//! go into new data and video files, and the metadata is rewritten.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::Value;

use super::append::Existing;
use super::error::ExportError;
use super::frames::{EncodedEpisode, encode_episode};
use super::layout::{
    EPISODES_FILE, INFO_FILE, Layout, STATS_FILE, TASKS_FILE, data_file, image_key, video_file,
};
use super::source::{camera_names, export_arm_order, read_episode};
use super::stats::{ChannelHistogram, FeatureStats};
use super::tables::{Columns, TableWriter, tasks_batch, write_table};
use super::video::VideoStream;
use crate::episode::{EpisodeReader, Session};

/// Which recorded episodes an export takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EpisodeSelection {
    /// Episodes the index marks successful.
    Successful,
    /// Every episode in the index.
    All,
}

/// How to export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Frame rate of the dataset (default: the cameras' rate).
    pub fps: Option<u32>,
    /// Cameras to export (default: every camera of the first episode).
    pub cameras: Option<Vec<String>>,
    /// Also export depth maps (uint16 millimetres) as image features.
    pub depth: bool,
    /// Which episodes.
    pub episodes: EpisodeSelection,
    /// `info.json`'s `robot_type`.
    pub robot_type: String,
    /// Add to an existing export at the output instead of creating one.
    pub append: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            fps: None,
            cameras: None,
            depth: false,
            episodes: EpisodeSelection::Successful,
            robot_type: "aloha".into(),
            append: false,
        }
    }
}

/// Progress, reported after every episode.
#[derive(Clone, Debug)]
pub struct ExportProgress {
    /// Episodes done.
    pub done: usize,
    /// Episodes to do.
    pub total: usize,
    /// The episode just exported.
    pub episode: PathBuf,
}

/// What an export did.
#[derive(Clone, Debug)]
pub struct ExportReport {
    /// The dataset.
    pub out: PathBuf,
    /// Episodes added by this run, and the dataset's total.
    pub episodes_added: u64,
    pub total_episodes: u64,
    /// Frames added by this run, and the dataset's total.
    pub frames_added: u64,
    pub total_frames: u64,
    /// Recorded time exported by this run, seconds.
    pub recorded_s: f64,
    /// Size of the source MCAP files, bytes.
    pub source_bytes: u64,
    /// Size of the dataset, bytes.
    pub dataset_bytes: u64,
    /// Wall time, seconds.
    pub elapsed_s: f64,
    /// Episodes left out and why (not successful, too short).
    pub skipped: Skipped,
}

/// Episode files left out of an export, each with the reason.
pub type Skipped = Vec<(PathBuf, String)>;

/// The episode files of `sessions` that `selection` takes, in session and index order, and
/// those it leaves out.
pub fn select_episodes(
    sessions: &[PathBuf],
    selection: EpisodeSelection,
) -> Result<(Vec<PathBuf>, Skipped), ExportError> {
    let mut take = Vec::new();
    let mut skipped = Vec::new();
    let mut recorded = 0;
    for dir in sessions {
        let session = Session::open(dir)?;
        for e in session.entries() {
            recorded += 1;
            let path = dir.join(&e.file);
            if selection == EpisodeSelection::Successful && !e.success {
                skipped.push((path, "not successful (export with --episodes all)".into()));
            } else {
                take.push(path);
            }
        }
    }
    if take.is_empty() {
        let names: Vec<String> = sessions.iter().map(|p| p.display().to_string()).collect();
        let why = if recorded == 0 {
            "no episodes in the index".to_string()
        } else {
            format!("none of the {recorded} episodes is successful (export with --episodes all)")
        };
        return Err(ExportError::input(names.join(", "), why));
    }
    Ok((take, skipped))
}

/// Removes the build directory unless the export completed.
struct BuildDir {
    path: PathBuf,
    keep: bool,
}

impl Drop for BuildDir {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// A hidden sibling of `out` named for `what`, unique to this process.
fn sibling(out: &Path, what: &str) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    out.with_file_name(format!(".{name}.{what}-{}", std::process::id()))
}

/// Removes build directories of `out` left by exports that were killed (their process is gone).
fn remove_stale_builds(out: &Path) {
    let (Some(parent), Some(name)) = (out.parent(), out.file_name()) else {
        return;
    };
    let prefix = format!(".{}.partial-", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = file.strip_prefix(&prefix) else {
            continue;
        };
        let alive = Path::new("/proc").join(pid).exists() || !Path::new("/proc/self").exists();
        if !alive {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Exports the selected episodes of `sessions` to the LeRobot dataset `out`.
pub fn export(
    sessions: &[PathBuf],
    out: &Path,
    options: &ExportOptions,
    progress: &mut dyn FnMut(&ExportProgress),
) -> Result<ExportReport, ExportError> {
    let started = Instant::now();
    let out = if out.is_absolute() {
        out.to_path_buf()
    } else {
        std::env::current_dir()
            .map_err(ExportError::io(out))?
            .join(out)
    };
    match (out.exists(), options.append) {
        (true, false) => {
            return Err(ExportError::input(
                &out,
                "already exists: pass --append to add episodes to it, or choose another --out",
            ));
        }
        (false, true) => {
            return Err(ExportError::input(
                &out,
                "--append needs an existing export here",
            ));
        }
        _ => {}
    }
    let (episodes, mut skipped) = select_episodes(sessions, options.episodes)?;
    let existing = if options.append {
        Some(Existing::load(&out)?)
    } else {
        None
    };
    let layout = layout_of(&episodes[0], options, existing.as_ref())?;

    remove_stale_builds(&out);
    let build = BuildDir {
        path: sibling(&out, "partial"),
        keep: false,
    };
    std::fs::create_dir(&build.path).map_err(ExportError::io(&build.path))?;
    let (file_index, mut base_episode, mut base_frame) = match &existing {
        Some(e) => {
            e.link_into(&build.path)?;
            (e.next_file_index, e.total_episodes, e.total_frames)
        }
        None => (0, 0, 0),
    };
    let mut tasks: Vec<String> = existing
        .as_ref()
        .map(|e| e.tasks.clone())
        .unwrap_or_default();

    let mkdirs = |rel: &str| -> Result<PathBuf, ExportError> {
        let p = build.path.join(rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).map_err(ExportError::io(parent))?;
        }
        Ok(p)
    };
    let data_rel = data_file(file_index);
    let mut data = TableWriter::new(&mkdirs(&data_rel)?);
    let mut videos = Vec::new();
    for (cam, w, h) in &layout.cameras {
        let p = mkdirs(&video_file(&image_key(cam), file_index))?;
        videos.push(VideoStream::create(&p, *w, *h, layout.fps)?);
    }

    let mut rows: Vec<EncodedEpisode> = Vec::new();
    let mut source_bytes = 0;
    let mut recorded_ns = 0;
    for (i, path) in episodes.iter().enumerate() {
        let cameras: Vec<String> = layout.cameras.iter().map(|c| c.0.clone()).collect();
        let source = read_episode(path, &cameras, layout.depth, layout.fps)?;
        if source.frames.len() < 2 {
            skipped.push((path.clone(), "shorter than two frames".into()));
            continue;
        }
        source_bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        recorded_ns += source.frames.last().map_or(0, |f| f.stamp_ns)
            - source.frames.first().map_or(0, |f| f.stamp_ns);
        let task_index = match tasks.iter().position(|t| *t == source.task) {
            Some(k) => k,
            None => {
                tasks.push(source.task.clone());
                tasks.len() - 1
            }
        };
        let encoded = encode_episode(
            &source,
            &layout,
            &mut videos,
            base_episode,
            base_frame,
            task_index as i64,
        )?;
        data.write(&encoded.data)?;
        base_episode += 1;
        base_frame += encoded.length;
        rows.push(encoded);
        progress(&ExportProgress {
            done: i + 1,
            total: episodes.len(),
            episode: path.clone(),
        });
    }
    if rows.is_empty() {
        return Err(ExportError::input(
            &episodes[0],
            "no selected episode has two frames to export",
        ));
    }
    data.finish()?;
    for v in videos {
        v.finish()?;
    }

    write_meta(
        &build.path,
        &layout,
        &rows,
        &tasks,
        existing.as_ref(),
        file_index,
    )?;
    let total_episodes = base_episode;
    let total_frames = base_frame;
    install(&build.path, &out, options.append)?;
    let mut build = build;
    build.keep = true;
    let frames_added: u64 = rows.iter().map(|r| r.length).sum();
    Ok(ExportReport {
        dataset_bytes: dir_bytes(&out),
        out,
        episodes_added: rows.len() as u64,
        total_episodes,
        frames_added,
        total_frames,
        recorded_s: recorded_ns as f64 * 1e-9,
        source_bytes,
        elapsed_s: started.elapsed().as_secs_f64(),
        skipped,
    })
}

/// The layout from the first episode and the options, checked against an existing dataset.
fn layout_of(
    first: &Path,
    options: &ExportOptions,
    existing: Option<&Existing>,
) -> Result<Layout, ExportError> {
    let reader = EpisodeReader::open(first)?;
    let meta = reader.meta();
    let names: Vec<String> = match &options.cameras {
        Some(c) => c.clone(),
        None => meta.cameras.iter().map(|c| c.name.clone()).collect(),
    };
    let mut cameras = Vec::new();
    for name in &names {
        let Some(spec) = meta.cameras.iter().find(|c| &c.name == name) else {
            return Err(ExportError::input(
                first,
                format!(
                    "no camera `{name}` in this episode (it has: {})",
                    camera_names(meta)
                ),
            ));
        };
        cameras.push((name.clone(), spec.intrinsics.width, spec.intrinsics.height));
    }
    let fps = match options.fps {
        Some(f) if f > 0 => f,
        Some(_) => return Err(ExportError::input(first, "--fps must be positive")),
        None => meta.camera_fps.round().max(1.0) as u32,
    };
    let layout = Layout {
        fps,
        arms: export_arm_order(&meta.arms),
        cameras,
        depth: options.depth,
        robot_type: options.robot_type.clone(),
    };
    if let Some(e) = existing
        && e.features != layout.features()
    {
        return Err(ExportError::input(
            &e.root,
            "its features (fps, cameras, arms, depth) differ from this export's: append \
             only episodes exported the same way",
        ));
    }
    Ok(layout)
}

/// Writes the episodes, tasks, stats and info files.
fn write_meta(
    root: &Path,
    layout: &Layout,
    rows: &[EncodedEpisode],
    tasks: &[String],
    existing: Option<&Existing>,
    file_index: u64,
) -> Result<(), ExportError> {
    let episodes_path = root.join(EPISODES_FILE);
    if let Some(parent) = episodes_path.parent() {
        std::fs::create_dir_all(parent).map_err(ExportError::io(parent))?;
    }
    let mut c = Columns::default();
    c.int64("episode_index", rows.iter().map(|r| r.episode_index));
    let task_lists: Vec<Vec<String>> = rows.iter().map(|r| vec![r.task.clone()]).collect();
    c.string_lists("tasks", &task_lists);
    c.int64("length", rows.iter().map(|r| r.length as i64));
    c.int64("data/chunk_index", rows.iter().map(|_| 0));
    c.int64("data/file_index", rows.iter().map(|_| file_index as i64));
    c.int64("dataset_from_index", rows.iter().map(|r| r.from_index));
    c.int64(
        "dataset_to_index",
        rows.iter().map(|r| r.from_index + r.length as i64),
    );
    for (k, (cam, _, _)) in layout.cameras.iter().enumerate() {
        let key = image_key(cam);
        c.int64(&format!("videos/{key}/chunk_index"), rows.iter().map(|_| 0));
        c.int64(
            &format!("videos/{key}/file_index"),
            rows.iter().map(|_| file_index as i64),
        );
        c.float64(
            &format!("videos/{key}/from_timestamp"),
            rows.iter().map(|r| r.video_span[k].0),
        );
        c.float64(
            &format!("videos/{key}/to_timestamp"),
            rows.iter().map(|r| r.video_span[k].1),
        );
    }
    c.int64("meta/episodes/chunk_index", rows.iter().map(|_| 0));
    c.int64("meta/episodes/file_index", rows.iter().map(|_| 0));
    let feature_keys: Vec<String> = rows[0].stats.keys().cloned().collect();
    for key in &feature_keys {
        let per: Vec<&FeatureStats> = rows.iter().filter_map(|r| r.stats.get(key)).collect();
        c.stats(key, &per);
    }
    let batch = c.into_batch(&episodes_path, vec![])?;
    let mut w = TableWriter::new(&episodes_path);
    if let Some(e) = existing {
        for old in &e.episode_batches {
            if old.schema() != batch.schema() {
                return Err(ExportError::input(
                    e.root.join(EPISODES_FILE),
                    "its columns differ from this export's: append only to exports of this tool",
                ));
            }
            w.write(old)?;
        }
    }
    w.write(&batch)?;
    w.finish()?;

    let tasks_path = root.join(TASKS_FILE);
    write_table(&tasks_path, &tasks_batch(&tasks_path, tasks)?)?;

    // Dataset statistics: exact over this run's frames; on append, combined with the existing
    // dataset's the way LeRobot combines episodes.
    let mut stats = serde_json::Map::new();
    for key in &feature_keys {
        let Some(new) = dataset_stats(rows, key) else {
            continue;
        };
        let combined = match existing.and_then(|e| e.stats(key, new.shape)) {
            Some(old) => FeatureStats::aggregate(&[old, new.clone()]).unwrap_or(new),
            None => new,
        };
        stats.insert(key.clone(), combined.to_json());
    }
    write_json(&root.join(STATS_FILE), &Value::Object(stats))?;
    let (episodes, frames) = match existing {
        Some(e) => (e.total_episodes, e.total_frames),
        None => (0, 0),
    };
    let info = layout.info(
        episodes + rows.len() as u64,
        frames + rows.iter().map(|r| r.length).sum::<u64>(),
        tasks.len() as u64,
    );
    write_json(&root.join(INFO_FILE), &info)
}

/// Exact statistics of `key` over all of `rows`.
fn dataset_stats(rows: &[EncodedEpisode], key: &str) -> Option<FeatureStats> {
    if let Some((dim, _)) = rows[0].values.get(key) {
        let mut all = Vec::new();
        for r in rows {
            all.extend_from_slice(&r.values.get(key)?.1);
        }
        return Some(FeatureStats::of_vectors(&all, *dim));
    }
    let first: &ChannelHistogram = rows[0].histograms.get(key)?;
    let mut h = ChannelHistogram::new(first.bins.len(), first.bins[0].len(), first.scale);
    for r in rows {
        h.merge(r.histograms.get(key)?);
    }
    Some(FeatureStats::of_histogram(&h))
}

/// Writes pretty JSON and syncs it.
fn write_json(path: &Path, v: &Value) -> Result<(), ExportError> {
    let text =
        serde_json::to_string_pretty(v).map_err(|e| ExportError::output(path)(e.to_string()))?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(ExportError::io(parent))?;
    }
    std::fs::write(path, text).map_err(ExportError::io(path))
}

/// Renames the finished build to `out`, replacing the dataset it extends.
fn install(build: &Path, out: &Path, replace: bool) -> Result<(), ExportError> {
    if replace {
        let old = sibling(out, "replaced");
        std::fs::rename(out, &old).map_err(ExportError::io(out))?;
        if let Err(e) = std::fs::rename(build, out) {
            let _ = std::fs::rename(&old, out);
            return Err(ExportError::io(out)(e));
        }
        let _ = std::fs::remove_dir_all(&old);
        Ok(())
    } else {
        std::fs::rename(build, out).map_err(ExportError::io(out))
    }
}

/// Total size of the files under `dir`.
pub fn dir_bytes(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => dir_bytes(&e.path()),
            _ => e.metadata().map(|m| m.len()).unwrap_or(0),
        })
        .sum()
}
