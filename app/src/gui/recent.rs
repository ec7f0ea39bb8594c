//! The episodes and checkpoints opened lately, kept in the app's config directory
//! (`$XDG_CONFIG_HOME/geomvla/recent.json`, else `~/.config/geomvla/recent.json`) so the
//! Debug screen can offer them again.

use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// How many of each kind are kept.
pub const RECENT_KEPT: usize = 10;

/// Recently opened episodes and checkpoints, newest first, stored at `file` when there is
/// one.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recent {
    pub episodes: Vec<PathBuf>,
    pub checkpoints: Vec<PathBuf>,
    file: Option<PathBuf>,
}

/// Where the app keeps its list, from the environment; `None` without a home directory.
pub fn default_file() -> Option<PathBuf> {
    let config = std::env::var_os("XDG_CONFIG_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config")))?;
    Some(config.join("geomvla").join("recent.json"))
}

impl Recent {
    /// The list stored at `file` (empty when the file is missing; a damaged file is named in
    /// the error and left as it is until the next save replaces it).
    pub fn load(file: &Path) -> (Self, Option<String>) {
        let mut recent = Self {
            file: Some(file.to_path_buf()),
            ..Self::default()
        };
        let text = match std::fs::read_to_string(file) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return (recent, None),
            Err(e) => return (recent, Some(format!("{}: {e}", file.display()))),
        };
        let value: Value = match serde_json::from_str(&text) {
            Ok(v) => v,
            Err(e) => {
                return (
                    recent,
                    Some(format!("{}: not a recent-files list ({e})", file.display())),
                );
            }
        };
        let paths = |key: &str| -> Vec<PathBuf> {
            value[key]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|p| p.as_str().map(PathBuf::from))
                        .take(RECENT_KEPT)
                        .collect()
                })
                .unwrap_or_default()
        };
        recent.episodes = paths("episodes");
        recent.checkpoints = paths("checkpoints");
        (recent, None)
    }

    /// Puts `path` first among the episodes and saves.
    pub fn opened_episode(&mut self, path: &Path) -> Result<(), String> {
        push_front(&mut self.episodes, path);
        self.save()
    }

    /// Puts `path` first among the checkpoints and saves.
    pub fn opened_checkpoint(&mut self, path: &Path) -> Result<(), String> {
        push_front(&mut self.checkpoints, path);
        self.save()
    }

    fn save(&self) -> Result<(), String> {
        let Some(file) = &self.file else {
            return Ok(());
        };
        let strings =
            |v: &[PathBuf]| -> Vec<String> { v.iter().map(|p| p.display().to_string()).collect() };
        let text = serde_json::to_string_pretty(&json!({
            "episodes": strings(&self.episodes),
            "checkpoints": strings(&self.checkpoints),
        }))
        .map_err(|e| e.to_string())?;
        let write = || -> std::io::Result<()> {
            if let Some(dir) = file.parent() {
                std::fs::create_dir_all(dir)?;
            }
            // Written beside and renamed, so a crash never leaves half a list.
            let tmp = file.with_extension("json.tmp");
            std::fs::write(&tmp, text)?;
            std::fs::rename(&tmp, file)
        };
        write().map_err(|e| format!("{}: {e}", file.display()))
    }
}

fn push_front(list: &mut Vec<PathBuf>, path: &Path) {
    list.retain(|p| p != path);
    list.insert(0, path.to_path_buf());
    list.truncate(RECENT_KEPT);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_list_keeps_the_newest_first_without_repeats_and_survives_a_reload() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("cfg").join("recent.json");
        let (mut r, err) = Recent::load(&file);
        assert_eq!((r.episodes.len(), err), (0, None));
        for i in 0..12 {
            r.opened_episode(Path::new(&format!("/data/episode_{i:06}.mcap")))
                .unwrap();
        }
        r.opened_episode(Path::new("/data/episode_000005.mcap"))
            .unwrap();
        r.opened_checkpoint(Path::new("/runs/s35")).unwrap();
        let (again, err) = Recent::load(&file);
        assert_eq!(err, None);
        assert_eq!(again, r);
        assert_eq!(again.episodes.len(), RECENT_KEPT);
        assert_eq!(again.episodes[0], Path::new("/data/episode_000005.mcap"));
        assert_eq!(again.episodes[1], Path::new("/data/episode_000011.mcap"));
        assert_eq!(again.checkpoints, [PathBuf::from("/runs/s35")]);
    }

    #[test]
    fn a_damaged_list_is_named_and_not_overwritten_by_loading() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("recent.json");
        std::fs::write(&file, "{ not json").unwrap();
        let (r, err) = Recent::load(&file);
        assert!(r.episodes.is_empty());
        let err = err.unwrap();
        assert!(
            err.contains("recent.json") && err.contains("not a recent-files list"),
            "{err}"
        );
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "{ not json");
    }
}
