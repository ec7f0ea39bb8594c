//! An egui-drawn file and folder picker (no desktop portal needed, so it works under Xvfb
//! and in kittest): browse folders, pick an `.mcap` episode, a checkpoint folder (one holding
//! `config.json`), a station or rig `.toml` file or a session folder, or type a folder to go
//! to.

use std::path::{Path, PathBuf};

/// What the picker picks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PickKind {
    /// An episode file (`*.mcap`).
    Episode,
    /// A checkpoint folder (with `config.json`).
    Checkpoint,
    /// A station or rig file (`*.toml`).
    Toml,
    /// Any folder (a session folder: it need not hold anything yet).
    Folder,
}

impl PickKind {
    fn title(self) -> &'static str {
        match self {
            PickKind::Episode => "Open an episode (.mcap)",
            PickKind::Checkpoint => "Choose a checkpoint folder",
            PickKind::Toml => "Choose a station or rig file (.toml)",
            PickKind::Folder => "Choose a folder",
        }
    }

    /// The file extension this kind picks (`None`: it picks folders).
    fn extension(self) -> Option<&'static str> {
        match self {
            PickKind::Episode => Some("mcap"),
            PickKind::Toml => Some("toml"),
            PickKind::Checkpoint | PickKind::Folder => None,
        }
    }
}

/// One entry of the folder shown.
#[derive(Clone, Debug, PartialEq)]
struct Entry {
    name: String,
    path: PathBuf,
    is_dir: bool,
    /// A folder holding `config.json`.
    is_checkpoint: bool,
}

/// The picker's state while it is open.
#[derive(Clone, Debug)]
pub struct FilePicker {
    kind: PickKind,
    dir: PathBuf,
    entries: Vec<Entry>,
    /// The folder typed into "Go to".
    pub go_to: String,
    /// Why the last folder could not be listed, naming it.
    pub error: Option<String>,
}

/// What the user did with the picker this frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Picked {
    Nothing,
    Cancelled,
    Path(PathBuf),
}

impl FilePicker {
    /// A picker for `kind` showing `start` (a folder, or the folder of a file; the current
    /// folder when neither exists).
    pub fn new(kind: PickKind, start: &Path) -> Self {
        let dir = if start.is_dir() {
            start.to_path_buf()
        } else {
            start
                .parent()
                .filter(|p| p.is_dir())
                .map(Path::to_path_buf)
                .or_else(|| std::env::current_dir().ok())
                .unwrap_or_else(|| PathBuf::from("/"))
        };
        let mut picker = Self {
            kind,
            dir: dir.clone(),
            entries: Vec::new(),
            go_to: String::new(),
            error: None,
        };
        picker.show_dir(&dir);
        picker
    }

    /// The folder shown.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Lists `dir` (folders first, then the files `kind` picks, by name); on an error the
    /// folder shown stays and the error names `dir`.
    pub fn show_dir(&mut self, dir: &Path) {
        let read = match std::fs::read_dir(dir) {
            Ok(r) => r,
            Err(e) => {
                self.error = Some(format!("{}: {e}", dir.display()));
                return;
            }
        };
        let mut entries: Vec<Entry> = read
            .filter_map(Result::ok)
            .filter_map(|e| {
                let path = e.path();
                let is_dir = path.is_dir();
                let wanted = is_dir
                    || self
                        .kind
                        .extension()
                        .is_some_and(|want| path.extension().is_some_and(|x| x == want));
                wanted.then(|| Entry {
                    name: e.file_name().to_string_lossy().into_owned(),
                    is_checkpoint: is_dir && path.join("config.json").is_file(),
                    path,
                    is_dir,
                })
            })
            .collect();
        entries.sort_by(|a, b| b.is_dir.cmp(&a.is_dir).then(a.name.cmp(&b.name)));
        self.entries = entries;
        self.dir = dir.to_path_buf();
        self.error = None;
    }

    /// Draws the picker window.
    pub fn show(&mut self, ctx: &egui::Context) -> Picked {
        let mut picked = Picked::Nothing;
        let mut go: Option<PathBuf> = None;
        egui::Window::new(self.kind.title())
            .collapsible(false)
            .default_size([520.0, 420.0])
            .show(ctx, |ui| {
                ui.horizontal(|ui| {
                    if ui.button("Up").clicked()
                        && let Some(parent) = self.dir.parent()
                    {
                        go = Some(parent.to_path_buf());
                    }
                    ui.label(self.dir.display().to_string());
                });
                ui.horizontal(|ui| {
                    let label = ui.label("Go to:");
                    let field = ui
                        .add(
                            egui::TextEdit::singleline(&mut self.go_to)
                                .hint_text("a folder")
                                .desired_width(320.0),
                        )
                        .labelled_by(label.id);
                    let entered =
                        field.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter));
                    if ui.button("Go").clicked() || entered {
                        go = Some(PathBuf::from(self.go_to.trim()));
                    }
                });
                if let Some(e) = &self.error {
                    ui.colored_label(egui::Color32::from_rgb(255, 90, 90), e);
                }
                ui.separator();
                egui::ScrollArea::vertical()
                    .max_height(300.0)
                    .show(ui, |ui| {
                        if self.entries.is_empty() {
                            ui.weak("(nothing to pick here)");
                        }
                        for e in &self.entries {
                            let text = match (e.is_dir, e.is_checkpoint) {
                                (true, true) => format!("{}/  (checkpoint)", e.name),
                                (true, false) => format!("{}/", e.name),
                                (false, _) => e.name.clone(),
                            };
                            if ui.selectable_label(false, text).clicked() {
                                match (self.kind, e.is_dir, e.is_checkpoint) {
                                    (PickKind::Checkpoint, true, true)
                                    | (PickKind::Episode | PickKind::Toml, false, _) => {
                                        picked = Picked::Path(e.path.clone());
                                    }
                                    _ => go = Some(e.path.clone()),
                                }
                            }
                        }
                    });
                ui.separator();
                ui.horizontal(|ui| {
                    if matches!(self.kind, PickKind::Checkpoint | PickKind::Folder)
                        && ui.button("Choose this folder").clicked()
                    {
                        picked = Picked::Path(self.dir.clone());
                    }
                    if ui.button("Cancel").clicked() {
                        picked = Picked::Cancelled;
                    }
                });
            });
        if let Some(dir) = go {
            self.show_dir(&dir);
        }
        picked
    }
}

/// Draws the picker open in `slot` (with the field it fills) and closes it on a pick or a
/// cancel: the field and the path picked this frame.
pub fn show_open<T: Copy>(
    slot: &mut Option<(T, FilePicker)>,
    ctx: &egui::Context,
) -> Option<(T, PathBuf)> {
    let (target, picker) = slot.as_mut()?;
    let target = *target;
    match picker.show(ctx) {
        Picked::Nothing => None,
        Picked::Cancelled => {
            *slot = None;
            None
        }
        Picked::Path(path) => {
            *slot = None;
            Some((target, path))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_lists_subfolders_then_episodes_and_marks_checkpoints() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("runs")).unwrap();
        std::fs::create_dir(dir.path().join("s35")).unwrap();
        std::fs::write(dir.path().join("s35").join("config.json"), "{}").unwrap();
        std::fs::write(dir.path().join("b.mcap"), "").unwrap();
        std::fs::write(dir.path().join("a.mcap"), "").unwrap();
        std::fs::write(dir.path().join("notes.txt"), "").unwrap();
        let p = FilePicker::new(PickKind::Episode, &dir.path().join("a.mcap"));
        assert_eq!(p.dir(), dir.path());
        let names: Vec<(&str, bool)> = p
            .entries
            .iter()
            .map(|e| (e.name.as_str(), e.is_checkpoint))
            .collect();
        assert_eq!(
            names,
            [
                ("runs", false),
                ("s35", true),
                ("a.mcap", false),
                ("b.mcap", false)
            ]
        );
        let c = FilePicker::new(PickKind::Checkpoint, dir.path());
        assert_eq!(c.entries.len(), 2, "folders only");
        std::fs::write(dir.path().join("station.toml"), "").unwrap();
        let t = FilePicker::new(PickKind::Toml, dir.path());
        let names: Vec<&str> = t.entries.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["runs", "s35", "station.toml"]);
    }

    #[test]
    fn a_missing_folder_is_named_and_the_listing_kept() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = FilePicker::new(PickKind::Episode, dir.path());
        let missing = dir.path().join("nowhere");
        p.show_dir(&missing);
        let err = p.error.clone().unwrap();
        assert!(err.contains("nowhere"), "{err}");
        assert_eq!(p.dir(), dir.path());
    }
}
