//! `metrics.csv`: one row per optimiser step, kept to the steps the weights have seen.

use std::path::{Path, PathBuf};

use super::error::{TrainError, file_err};
use super::report::StepReport;

/// Per-step metrics, appended while training.
pub const METRICS_FILE: &str = "metrics.csv";

/// `metrics.csv`, kept to the steps the weights have seen: on resume, rows past the resumed
/// step (written after the last checkpoint) are dropped.
pub(super) struct MetricsCsv {
    path: PathBuf,
    rows: Vec<String>,
}

impl MetricsCsv {
    /// Opens (or starts) `path`, dropping the rows past `step`.
    pub(super) fn open(path: &Path, step: usize) -> Result<Self, TrainError> {
        let rows = match std::fs::read_to_string(path) {
            Ok(text) => text
                .lines()
                .skip(1)
                .filter(|l| {
                    l.split(',')
                        .next()
                        .and_then(|s| s.parse::<usize>().ok())
                        .is_some_and(|s| s <= step)
                })
                .map(str::to_string)
                .collect(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(file_err(path, e)),
        };
        let csv = Self {
            path: path.to_path_buf(),
            rows,
        };
        csv.write()?;
        Ok(csv)
    }

    /// Appends the row of `r`.
    pub(super) fn push(&mut self, r: &StepReport) -> Result<(), TrainError> {
        use std::io::Write;
        let row = r.csv_row();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(|e| file_err(&self.path, e))?;
        writeln!(f, "{row}").map_err(|e| file_err(&self.path, e))?;
        self.rows.push(row);
        Ok(())
    }

    fn write(&self) -> Result<(), TrainError> {
        let mut text = String::from(StepReport::CSV_HEADER);
        text.push('\n');
        for r in &self.rows {
            text.push_str(r);
            text.push('\n');
        }
        std::fs::write(&self.path, text).map_err(|e| file_err(&self.path, e))
    }
}
