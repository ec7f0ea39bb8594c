//! An existing export read for `--append`: its features, tasks, episode rows and statistics,
//! and its data and video files, linked unchanged into the new build.

use std::path::{Path, PathBuf};

use arrow_array::{Array, Int64Array, RecordBatch, StringArray};
use serde_json::Value;

use super::error::ExportError;
use super::layout::{CODEBASE_VERSION, EPISODES_FILE, INFO_FILE, STATS_FILE, TASKS_FILE};
use super::stats::{FeatureStats, StatsShape};
use super::tables::read_table;

/// An export being appended to.
pub struct Existing {
    /// Its directory.
    pub root: PathBuf,
    /// `info.json`'s `features`.
    pub features: Value,
    /// Tasks by task index.
    pub tasks: Vec<String>,
    /// The rows of its episodes table.
    pub episode_batches: Vec<RecordBatch>,
    /// `meta/stats.json`.
    pub stats_json: Value,
    /// Its totals.
    pub total_episodes: u64,
    pub total_frames: u64,
    /// The first data and video file index not in use.
    pub next_file_index: u64,
}

impl Existing {
    /// Reads the export at `root`.
    pub fn load(root: &Path) -> Result<Self, ExportError> {
        let info_path = root.join(INFO_FILE);
        let info = read_json(&info_path)?;
        if info["codebase_version"] != CODEBASE_VERSION {
            return Err(ExportError::input(
                &info_path,
                format!(
                    "codebase_version is {}, only {CODEBASE_VERSION} can be appended to",
                    info["codebase_version"]
                ),
            ));
        }
        let count = |key: &str| {
            info[key]
                .as_u64()
                .ok_or_else(|| ExportError::input(&info_path, format!("`{key}` is not a count")))
        };
        let (total_episodes, total_frames) = (count("total_episodes")?, count("total_frames")?);

        let tasks_path = root.join(TASKS_FILE);
        let mut tasks: Vec<(i64, String)> = Vec::new();
        for b in read_table(&tasks_path)? {
            let col = |name: &str| {
                b.column_by_name(name)
                    .ok_or_else(|| ExportError::input(&tasks_path, format!("no `{name}` column")))
            };
            let index = col("task_index")?.as_any().downcast_ref::<Int64Array>();
            let task = col("task")?.as_any().downcast_ref::<StringArray>();
            let (Some(index), Some(task)) = (index, task) else {
                return Err(ExportError::input(
                    &tasks_path,
                    "`task_index` is not int64 or `task` not a string",
                ));
            };
            for i in 0..b.num_rows() {
                tasks.push((index.value(i), task.value(i).to_string()));
            }
        }
        tasks.sort();
        if tasks.iter().enumerate().any(|(i, (k, _))| *k != i as i64) {
            return Err(ExportError::input(
                &tasks_path,
                "task indices are not 0…N−1",
            ));
        }

        let episode_batches = read_table(&root.join(EPISODES_FILE))?;
        let rows: usize = episode_batches.iter().map(RecordBatch::num_rows).sum();
        if rows as u64 != total_episodes {
            return Err(ExportError::input(
                root.join(EPISODES_FILE),
                format!("{rows} episode rows, but info.json counts {total_episodes}"),
            ));
        }
        let next_file_index = max_file_index(&root.join("data/chunk-000")).map_or(0, |i| i + 1);
        Ok(Self {
            root: root.to_path_buf(),
            features: info["features"].clone(),
            tasks: tasks.into_iter().map(|(_, t)| t).collect(),
            episode_batches,
            stats_json: read_json(&root.join(STATS_FILE))?,
            total_episodes,
            total_frames,
            next_file_index,
        })
    }

    /// The dataset statistics of `key`, if `stats.json` has them.
    pub fn stats(&self, key: &str, shape: StatsShape) -> Option<FeatureStats> {
        FeatureStats::from_json(self.stats_json.get(key)?, shape)
    }

    /// Hard-links (or copies, across file systems) its data and video files into `build`.
    pub fn link_into(&self, build: &Path) -> Result<(), ExportError> {
        for top in ["data", "videos"] {
            link_tree(&self.root.join(top), &build.join(top))?;
        }
        Ok(())
    }
}

fn read_json(path: &Path) -> Result<Value, ExportError> {
    let text = std::fs::read_to_string(path).map_err(ExportError::io(path))?;
    serde_json::from_str(&text).map_err(|e| ExportError::input(path, format!("not JSON: {e}")))
}

/// The largest `NNN` of the `file-NNN.*` files in `dir`.
fn max_file_index(dir: &Path) -> Option<u64> {
    std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_prefix("file-")?.split('.').next()?.parse().ok()
        })
        .max()
}

fn link_tree(from: &Path, to: &Path) -> Result<(), ExportError> {
    let entries = match std::fs::read_dir(from) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(ExportError::io(from)(e)),
    };
    std::fs::create_dir_all(to).map_err(ExportError::io(to))?;
    for entry in entries {
        let entry = entry.map_err(ExportError::io(from))?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if entry.file_type().map_err(ExportError::io(&src))?.is_dir() {
            link_tree(&src, &dst)?;
        } else if std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst).map_err(ExportError::io(&src))?;
        }
    }
    Ok(())
}
