//! The dataset's layout: LeRobot v3.0 paths, feature definitions and `meta/info.json`.

use serde_json::{Value, json};

use crate::station::arm::JOINT_NAMES;

/// The layout version LeRobot checks (`CODEBASE_VERSION`).
pub const CODEBASE_VERSION: &str = "v3.0";
/// Files per chunk directory (LeRobot's default).
pub const CHUNKS_SIZE: u64 = 1000;
/// LeRobot's default size limits, recorded in `info.json`.
pub const DATA_FILES_SIZE_IN_MB: u64 = 100;
/// See [`DATA_FILES_SIZE_IN_MB`].
pub const VIDEO_FILES_SIZE_IN_MB: u64 = 200;
/// The path templates LeRobot formats.
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// See [`DATA_PATH`].
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// The episodes table.
pub const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";
/// The tasks table.
pub const TASKS_FILE: &str = "meta/tasks.parquet";
/// The dataset info.
pub const INFO_FILE: &str = "meta/info.json";
/// The dataset statistics.
pub const STATS_FILE: &str = "meta/stats.json";

/// The data file `file_index` of chunk 0.
pub fn data_file(file_index: u64) -> String {
    format!("data/chunk-000/file-{file_index:03}.parquet")
}

/// The video file `file_index` of chunk 0 for feature `key`.
pub fn video_file(key: &str, file_index: u64) -> String {
    format!("videos/{key}/chunk-000/file-{file_index:03}.mp4")
}

/// The feature key of a camera's colour video.
pub fn image_key(camera: &str) -> String {
    format!("observation.images.{camera}")
}

/// The feature key of a camera's depth map.
pub fn depth_key(camera: &str) -> String {
    format!("observation.images.{camera}_depth")
}

/// Joint names of the exported arms, `<arm>_<joint>` (LeRobot's ALOHA naming).
pub fn joint_names(arms: &[String]) -> Vec<String> {
    arms.iter()
        .flat_map(|a| JOINT_NAMES.iter().map(move |j| format!("{a}_{j}")))
        .collect()
}

/// What the export holds, fixed by the first episode (and by the dataset appended to).
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// Frames per second of the grid and the videos.
    pub fps: u32,
    /// Arms in export order.
    pub arms: Vec<String>,
    /// Cameras exported, with their frame size (width, height).
    pub cameras: Vec<(String, u32, u32)>,
    /// Whether depth maps are exported.
    pub depth: bool,
    /// `info.json`'s `robot_type`.
    pub robot_type: String,
}

impl Layout {
    /// The `features` of `info.json`.
    pub fn features(&self) -> Value {
        let names = joint_names(&self.arms);
        let vector =
            |names: &[String]| json!({"dtype": "float32", "shape": [names.len()], "names": names});
        let mut f = serde_json::Map::new();
        f.insert("observation.state".into(), vector(&names));
        f.insert("action".into(), vector(&names));
        for (cam, w, h) in &self.cameras {
            f.insert(
                image_key(cam),
                json!({
                    "dtype": "video",
                    "shape": [h, w, 3],
                    "names": ["height", "width", "channels"],
                    "info": {
                        "video.height": h,
                        "video.width": w,
                        "video.codec": "h264",
                        "video.pix_fmt": "yuv420p",
                        "video.is_depth_map": false,
                        "video.fps": self.fps,
                        "video.channels": 3,
                        "has_audio": false,
                        "is_depth_map": false
                    }
                }),
            );
            if self.depth {
                f.insert(
                    depth_key(cam),
                    json!({
                        "dtype": "image",
                        "shape": [h, w, 1],
                        "names": ["height", "width", "channels"],
                        "info": {"is_depth_map": true, "depth_unit": "mm"}
                    }),
                );
            }
        }
        for (key, dtype) in [
            ("timestamp", "float32"),
            ("frame_index", "int64"),
            ("episode_index", "int64"),
            ("index", "int64"),
            ("task_index", "int64"),
        ] {
            f.insert(
                key.into(),
                json!({"dtype": dtype, "shape": [1], "names": null}),
            );
        }
        Value::Object(f)
    }

    /// `meta/info.json` for a dataset of `episodes` episodes, `frames` frames and `tasks` tasks.
    pub fn info(&self, episodes: u64, frames: u64, tasks: u64) -> Value {
        json!({
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": episodes,
            "total_frames": frames,
            "total_tasks": tasks,
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": self.fps,
            "splits": {"train": format!("0:{episodes}")},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": self.features(),
            "tools": null
        })
    }
}
