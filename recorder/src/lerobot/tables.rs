//! The parquet tables of a LeRobot v3.0 dataset, written with arrow (snappy): the frames
//! (`data/…`, one row group per episode), the episodes (`meta/episodes/…`) and the tasks
//! (`meta/tasks.parquet`, a pandas frame indexed by `task`).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{
    FixedSizeListBuilder, Float32Builder, Float64Builder, Int64Builder, ListBuilder, StringBuilder,
};
use arrow_array::{
    ArrayRef, BinaryArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use super::error::ExportError;
use super::stats::{FeatureStats, StatsShape};

/// Columns of a table under construction, in order.
#[derive(Default)]
pub struct Columns {
    fields: Vec<Field>,
    arrays: Vec<ArrayRef>,
}

impl Columns {
    /// Appends a column.
    pub fn push(&mut self, name: &str, array: ArrayRef) {
        self.fields
            .push(Field::new(name, array.data_type().clone(), true));
        self.arrays.push(array);
    }

    /// An int64 column.
    pub fn int64(&mut self, name: &str, values: impl IntoIterator<Item = i64>) {
        self.push(name, Arc::new(Int64Array::from_iter_values(values)));
    }

    /// A float32 column.
    pub fn float32(&mut self, name: &str, values: impl IntoIterator<Item = f32>) {
        self.push(name, Arc::new(Float32Array::from_iter_values(values)));
    }

    /// A float64 column.
    pub fn float64(&mut self, name: &str, values: impl IntoIterator<Item = f64>) {
        let mut b = Float64Builder::new();
        b.extend(values.into_iter().map(Some));
        self.push(name, Arc::new(b.finish()));
    }

    /// A string column.
    pub fn string<'a>(&mut self, name: &str, values: impl IntoIterator<Item = &'a str>) {
        self.push(name, Arc::new(StringArray::from_iter_values(values)));
    }

    /// A `fixed_size_list<float32>[dim]` column from frame-major values.
    pub fn vectors(&mut self, name: &str, values: &[f32], dim: usize) {
        let mut b = FixedSizeListBuilder::new(Float32Builder::new(), dim as i32);
        for row in values.chunks_exact(dim) {
            b.values().append_slice(row);
            b.append(true);
        }
        self.push(name, Arc::new(b.finish()));
    }

    /// A `list<string>` column.
    pub fn string_lists(&mut self, name: &str, rows: &[Vec<String>]) {
        let mut b = ListBuilder::new(StringBuilder::new());
        for row in rows {
            for s in row {
                b.values().append_value(s);
            }
            b.append(true);
        }
        self.push(name, Arc::new(b.finish()));
    }

    /// Hugging Face's image column (`struct<bytes: binary, path: string>`) of encoded images.
    pub fn images(&mut self, name: &str, encoded: &[Vec<u8>]) {
        let bytes: BinaryArray = encoded.iter().map(|e| Some(e.as_slice())).collect();
        let paths = StringArray::from(vec![None::<&str>; encoded.len()]);
        let fields = Fields::from(vec![
            Field::new("bytes", DataType::Binary, true),
            Field::new("path", DataType::Utf8, true),
        ]);
        let s = StructArray::new(fields, vec![Arc::new(bytes), Arc::new(paths)], None);
        self.push(name, Arc::new(s));
    }

    /// The `stats/<feature>/<stat>` columns of one row per episode.
    pub fn stats(&mut self, feature: &str, per_episode: &[&FeatureStats]) {
        let Some(first) = per_episode.first() else {
            return;
        };
        let keys: Vec<&str> = first.named().iter().map(|(k, _)| *k).collect();
        for (i, key) in keys.iter().enumerate() {
            let name = format!("stats/{feature}/{key}");
            match first.shape {
                StatsShape::Vector => {
                    let mut b = ListBuilder::new(Float64Builder::new());
                    for s in per_episode {
                        b.values().append_slice(s.named()[i].1);
                        b.append(true);
                    }
                    self.push(&name, Arc::new(b.finish()));
                }
                StatsShape::Channels => {
                    let mut b =
                        ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
                    for s in per_episode {
                        for &v in s.named()[i].1 {
                            b.values().values().values().append_value(v);
                            b.values().values().append(true);
                            b.values().append(true);
                        }
                        b.append(true);
                    }
                    self.push(&name, Arc::new(b.finish()));
                }
            }
        }
        let mut b = ListBuilder::new(Int64Builder::new());
        for s in per_episode {
            b.values().append_value(s.count as i64);
            b.append(true);
        }
        self.push(&format!("stats/{feature}/count"), Arc::new(b.finish()));
    }

    /// The columns as one record batch, with schema metadata `metadata`.
    pub fn into_batch(
        self,
        path: &Path,
        metadata: Vec<(String, String)>,
    ) -> Result<RecordBatch, ExportError> {
        let schema = Schema::new(self.fields).with_metadata(metadata.into_iter().collect());
        RecordBatch::try_new(Arc::new(schema), self.arrays)
            .map_err(|e| ExportError::output(path)(format!("table: {e}")))
    }
}

/// A parquet file written one record batch (one row group) at a time.
pub struct TableWriter {
    path: PathBuf,
    writer: Option<ArrowWriter<File>>,
}

impl TableWriter {
    /// A writer for `path`; the file is created with the first batch.
    pub fn new(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
            writer: None,
        }
    }

    /// Appends `batch` as its own row group. Every batch must have the first one's schema.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<(), ExportError> {
        let fail = ExportError::output(&self.path);
        if self.writer.is_none() {
            let file = File::create(&self.path).map_err(ExportError::io(&self.path))?;
            let props = WriterProperties::builder()
                .set_compression(Compression::SNAPPY)
                .build();
            let w = ArrowWriter::try_new(file, batch.schema(), Some(props))
                .map_err(|e| ExportError::output(&self.path)(format!("parquet: {e}")))?;
            self.writer = Some(w);
        }
        let Some(w) = self.writer.as_mut() else {
            return Ok(());
        };
        w.write(batch)
            .and_then(|()| w.flush())
            .map_err(|e| fail(format!("parquet: {e}")))
    }

    /// Writes the footer and syncs the file.
    pub fn finish(self) -> Result<(), ExportError> {
        let Some(w) = self.writer else {
            return Ok(());
        };
        let file = w
            .into_inner()
            .map_err(|e| ExportError::output(&self.path)(format!("parquet: {e}")))?;
        file.sync_all().map_err(ExportError::io(&self.path))
    }
}

/// Writes one batch as a whole parquet file.
pub fn write_table(path: &Path, batch: &RecordBatch) -> Result<(), ExportError> {
    let mut w = TableWriter::new(path);
    w.write(batch)?;
    w.finish()
}

/// Every record batch of a parquet file.
pub fn read_table(path: &Path) -> Result<Vec<RecordBatch>, ExportError> {
    let bad = |e: String| ExportError::input(path, format!("parquet: {e}"));
    let file = File::open(path).map_err(ExportError::io(path))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| bad(e.to_string()))?
        .build()
        .map_err(|e| bad(e.to_string()))?;
    reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(e.to_string()))
}

/// The rows of each row group of a parquet file.
pub fn row_groups(path: &Path) -> Result<Vec<i64>, ExportError> {
    let file = File::open(path).map_err(ExportError::io(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| ExportError::input(path, format!("parquet: {e}")))?;
    Ok(builder
        .metadata()
        .row_groups()
        .iter()
        .map(|g| g.num_rows())
        .collect())
}

/// `meta/tasks.parquet`: a `task_index` column indexed by `task`, with the pandas metadata
/// that makes `pandas.read_parquet` restore `task` as the index.
pub fn tasks_batch(path: &Path, tasks: &[String]) -> Result<RecordBatch, ExportError> {
    let mut c = Columns::default();
    c.int64("task_index", 0..tasks.len() as i64);
    c.string("task", tasks.iter().map(String::as_str));
    let pandas = serde_json::json!({
        "index_columns": ["task"],
        "column_indexes": [{
            "name": null, "field_name": null, "pandas_type": "unicode",
            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}
        }],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "geomvla", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    c.into_batch(path, vec![("pandas".into(), pandas.to_string())])
}
