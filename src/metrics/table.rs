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
pub(crate) struct MetricRow {
    pub system: String,
    /// The scored data set's name (the training trace's file stem).
    pub dataset: String,
    pub model: String,
    pub fold: i64,
    /// `train`, `valid` or `test`.
    pub split: String,
    /// An observable's name or `all`.
    pub dimension: String,
    /// lr, or, r2, ks, r2_L, ks_L, train_s, test_s; for `angle` dimensions also r2_circ and
    /// r2_circ_L (R2 and R2(L) on the error wrapped into [−π, π), from circular means).
    pub metric: String,
    /// 1 for one-step metrics, L for r2_L/ks_L, null for times.
    pub horizon: Option<i64>,
    /// Null where the model has no density (deterministic models).
    pub value: Option<f64>,
    /// How densities were obtained: `exact`, or `none` for deterministic models.
    pub density: String,
    /// Why `value` is null where the model has a density but the metric is undefined (KS of
    /// a discrete observable); null otherwise.
    pub note: Option<String>,
}

pub(crate) fn schema() -> SchemaRef {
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
        Field::new("note", DataType::Utf8, true),
    ]))
}

pub(crate) fn write(rows: &[MetricRow], path: &Path) -> Result<()> {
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
        Arc::new(StringArray::from_iter(
            rows.iter().map(|r| r.note.as_deref()),
        )),
    ];
    let batch = RecordBatch::try_new(schema(), columns)?;
    write_zstd(path, &batch)
}

/// The sorted model CDF values at the truth of one (model, fold, split, dimension): the data
/// of the KS statistic and of the calibration plot.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationRow {
    pub model: String,
    pub fold: i64,
    pub split: String,
    pub dimension: String,
    pub sorted_cdf: Vec<f64>,
}

/// `calibration.parquet`: one row per scored entry — model, fold, split, dimension, rank i
/// (1-based), cdf F_(i) and the uniform quantile i/n.
pub(crate) fn write_calibration(rows: &[CalibrationRow], path: &Path) -> Result<()> {
    let fields = Arc::new(Schema::new(vec![
        Field::new("model", DataType::Utf8, false),
        Field::new("fold", DataType::Int64, false),
        Field::new("split", DataType::Utf8, false),
        Field::new("dimension", DataType::Utf8, false),
        Field::new("rank", DataType::Int64, false),
        Field::new("cdf", DataType::Float64, false),
        Field::new("uniform", DataType::Float64, false),
    ]));
    let expand = |f: &dyn Fn(&CalibrationRow) -> String| -> ArrayRef {
        let values: Vec<String> = rows
            .iter()
            .flat_map(|r| std::iter::repeat_n(f(r), r.sorted_cdf.len()))
            .collect();
        Arc::new(StringArray::from(values))
    };
    let n = |r: &CalibrationRow| r.sorted_cdf.len();
    let columns: Vec<ArrayRef> = vec![
        expand(&|r| r.model.clone()),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().flat_map(|r| std::iter::repeat_n(r.fold, n(r))),
        )),
        expand(&|r| r.split.clone()),
        expand(&|r| r.dimension.clone()),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().flat_map(|r| 1..=n(r) as i64),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().flat_map(|r| r.sorted_cdf.iter().copied()),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter()
                .flat_map(|r| (1..=n(r)).map(move |i| i as f64 / n(r) as f64)),
        )),
    ];
    let batch = RecordBatch::try_new(fields.clone(), columns)?;
    write_zstd(path, &batch)
}

/// Writes one record batch as a ZSTD-compressed Parquet file.
fn write_zstd(path: &Path, batch: &RecordBatch) -> Result<()> {
    crate::output::write_verified(
        path,
        |file| {
            let props = WriterProperties::builder()
                .set_compression(Compression::ZSTD(ZstdLevel::default()))
                .build();
            let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props))?;
            writer.write(batch)?;
            writer.close()?;
            Ok(())
        },
        crate::output::verify_parquet,
    )
}

/// Reads `calibration.parquet` back, regrouped per (model, fold, split, dimension).
pub fn read_calibration(path: &Path) -> Result<Vec<CalibrationRow>> {
    crate::guard::decoding("Parquet file", || read_calibration_unguarded(path))
}

fn read_calibration_unguarded(path: &Path) -> Result<Vec<CalibrationRow>> {
    use arrow::array::Array;
    let file = File::open(path).with_context(|| {
        format!(
            "{}: no calibration table (run `mbrl eval` first)",
            path.display()
        )
    })?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .with_context(|| format!("{}: not a readable Parquet file", path.display()))?
        .build()?;
    let mut out: Vec<CalibrationRow> = vec![];
    for batch in reader {
        let b = batch?;
        let get = |n: &str| {
            b.column_by_name(n)
                .with_context(|| format!("{}: column '{n}' missing", path.display()))
        };
        let text = |n: &str| -> Result<StringArray> {
            get(n)?
                .as_any()
                .downcast_ref::<StringArray>()
                .cloned()
                .with_context(|| format!("column '{n}' is not text"))
        };
        let (model, split, dim) = (text("model")?, text("split")?, text("dimension")?);
        let fold = get("fold")?
            .as_any()
            .downcast_ref::<Int64Array>()
            .cloned()
            .context("column 'fold' is not Int64")?;
        let cdf = get("cdf")?
            .as_any()
            .downcast_ref::<Float64Array>()
            .cloned()
            .context("column 'cdf' is not Float64")?;
        for i in 0..b.num_rows() {
            let same = out.last().is_some_and(|r| {
                r.model == model.value(i)
                    && r.fold == fold.value(i)
                    && r.split == split.value(i)
                    && r.dimension == dim.value(i)
            });
            if !same {
                out.push(CalibrationRow {
                    model: model.value(i).to_string(),
                    fold: fold.value(i),
                    split: split.value(i).to_string(),
                    dimension: dim.value(i).to_string(),
                    sorted_cdf: vec![],
                });
            }
            if !cdf.is_null(i) {
                out.last_mut()
                    .expect("pushed")
                    .sorted_cdf
                    .push(cdf.value(i));
            }
        }
    }
    Ok(out)
}
