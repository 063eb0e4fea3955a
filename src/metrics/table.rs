//! The long-format metric table (`metrics.parquet`): one row per (model, fold, split,
//! dimension, metric, horizon). Its column layout is a stable interface for polars users.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

#[derive(Debug, Clone, PartialEq)]
pub struct MetricRow {
    pub system: String,
    /// The scored data set's name (the training trace's file stem).
    pub dataset: String,
    pub model: String,
    pub fold: i64,
    /// `train`, `valid` or `test`.
    pub split: String,
    /// An observable's name or `all`.
    pub dimension: String,
    /// lr, or, r2, ks, r2_L, ks_L, train_s, test_s.
    pub metric: String,
    /// 1 for one-step metrics, L for r2_L/ks_L, null for times.
    pub horizon: Option<i64>,
    /// Null where the model has no density (deterministic models).
    pub value: Option<f64>,
    /// How densities were obtained: `exact`, or `none` for deterministic models.
    pub density: String,
}

pub fn schema() -> SchemaRef {
    let s = |n: &str| Field::new(n, DataType::Utf8, false);
    Arc::new(Schema::new(vec![
        s("system"),
        s("dataset"),
        s("model"),
        Field::new("fold", DataType::Int64, false),
        s("split"),
        s("dimension"),
        s("metric"),
        Field::new("horizon", DataType::Int64, true),
        Field::new("value", DataType::Float64, true),
        s("density"),
    ]))
}

pub fn write(rows: &[MetricRow], path: &Path) -> Result<()> {
    let strings = |f: fn(&MetricRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        strings(|r| &r.system),
        strings(|r| &r.dataset),
        strings(|r| &r.model),
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| r.fold))),
        strings(|r| &r.split),
        strings(|r| &r.dimension),
        strings(|r| &r.metric),
        Arc::new(Int64Array::from_iter(rows.iter().map(|r| r.horizon))),
        Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.value))),
        strings(|r| &r.density),
    ];
    let batch = RecordBatch::try_new(schema(), columns)?;
    let tmp = crate::trace::partial(path);
    let file = File::create(&tmp).with_context(|| format!("{}: cannot create", path.display()))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let mut writer = ArrowWriter::try_new(file, schema(), Some(props))?;
    writer.write(&batch)?;
    writer.close()?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("{}: cannot move into place", path.display()))?;
    Ok(())
}
