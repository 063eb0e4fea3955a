//! `epochs.parquet`: one row per (seed, epoch) of a loop run, written per seed and merged
//! per run; the one reader and writer of the file.

use std::path::Path;

use anyhow::{bail, Context, Result};

use super::run_folder::seed_dir;

/// One row of `epochs.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpochRow {
    /// The seed whose run the row belongs to.
    pub seed: u64,
    /// The epoch, from 1 (the random policy's episode).
    pub epoch: usize,
    /// The epoch's episode's mean reward per step.
    pub mean_reward: f64,
    /// Environment steps taken by the seed up to and including this epoch's episode.
    pub steps_so_far: usize,
    /// Wall-clock seconds the epoch's model took to fit; None for the random epoch and for
    /// rows rebuilt without the model's sidecar.
    pub train_s: Option<f64>,
    /// The fit's summed best validation loss over the model's units; None for the random
    /// epoch and where the model records no training.
    pub val_loss: Option<f64>,
    /// Median planning latency per step, in seconds; None for the random epoch and for
    /// rows rebuilt after a kill.
    pub plan_p50_s: Option<f64>,
    /// 95th-percentile planning latency per step, in seconds; None where `plan_p50_s` is.
    pub plan_p95_s: Option<f64>,
    /// The process's CPU time for the epoch (training, planning, the episode), in seconds:
    /// its cost in core-seconds, which neither other jobs on the machine nor a paused
    /// process inflate, unlike the wall-clock `train_s`. None for the random epoch, for
    /// rows rebuilt after a kill, and in files written before the column existed.
    pub cpu_s: Option<f64>,
    /// How many times the epoch's fit was retried after failing its health check; None for
    /// the random epoch and in files written before the column existed.
    pub fit_retries: Option<i64>,
    /// True when the epoch planned with a fit that never passed its check
    /// (`--keep-unhealthy`); None where `fit_retries` is.
    pub fit_unhealthy: Option<bool>,
}

impl EpochRow {
    /// The row of an epoch known only by its episode (the random epoch, a rebuilt row): no
    /// fit or planning figures.
    pub fn of_episode(seed: u64, epoch: usize, mean_reward: f64, steps_so_far: usize) -> Self {
        EpochRow {
            seed,
            epoch,
            mean_reward,
            steps_so_far,
            train_s: None,
            val_loss: None,
            plan_p50_s: None,
            plan_p95_s: None,
            cpu_s: None,
            fit_retries: None,
            fit_unhealthy: None,
        }
    }
}

fn epoch_schema() -> arrow::datatypes::SchemaRef {
    use arrow::datatypes::{DataType, Field, Schema};
    std::sync::Arc::new(Schema::new(vec![
        Field::new("seed", DataType::Int64, false),
        Field::new("epoch", DataType::Int64, false),
        Field::new("mean_reward", DataType::Float64, false),
        Field::new("steps_so_far", DataType::Int64, false),
        Field::new("train_s", DataType::Float64, true),
        Field::new("val_loss", DataType::Float64, true),
        Field::new("plan_p50_s", DataType::Float64, true),
        Field::new("plan_p95_s", DataType::Float64, true),
        Field::new("cpu_s", DataType::Float64, true),
        Field::new("fit_retries", DataType::Int64, true),
        Field::new("fit_unhealthy", DataType::Boolean, true),
    ]))
}

/// Writes `rows` to the Parquet file at `path`, replacing it only once the new file is
/// complete and reads back.
pub fn write_epoch_rows(rows: &[EpochRow], path: &Path) -> Result<()> {
    use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch};
    use std::sync::Arc;
    let ints = |f: fn(&EpochRow) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(f)))
    };
    let opt = |f: fn(&EpochRow) -> Option<f64>| -> ArrayRef {
        Arc::new(Float64Array::from_iter(rows.iter().map(f)))
    };
    let batch = RecordBatch::try_new(
        epoch_schema(),
        vec![
            ints(|r| r.seed as i64),
            ints(|r| r.epoch as i64),
            Arc::new(Float64Array::from_iter_values(
                rows.iter().map(|r| r.mean_reward),
            )),
            ints(|r| r.steps_so_far as i64),
            opt(|r| r.train_s),
            opt(|r| r.val_loss),
            opt(|r| r.plan_p50_s),
            opt(|r| r.plan_p95_s),
            opt(|r| r.cpu_s),
            Arc::new(Int64Array::from_iter(rows.iter().map(|r| r.fit_retries))),
            Arc::new(BooleanArray::from_iter(
                rows.iter().map(|r| r.fit_unhealthy),
            )),
        ],
    )?;
    crate::output::write_verified(
        path,
        |file| {
            let mut w = parquet::arrow::ArrowWriter::try_new(file, epoch_schema(), None)?;
            w.write(&batch)?;
            w.close()?;
            Ok(())
        },
        crate::output::verify_parquet,
    )
}

/// Reads the rows of the Parquet file at `path`; none when the file does not exist.
/// Columns added later may be absent (their fields are then None).
pub fn read_epoch_rows(path: &Path) -> Result<Vec<EpochRow>> {
    crate::guard::decoding("Parquet file", || read_epoch_rows_unguarded(path))
}

fn read_epoch_rows_unguarded(path: &Path) -> Result<Vec<EpochRow>> {
    use arrow::array::{Array, BooleanArray, Float64Array, Int64Array};
    if !path.exists() {
        return Ok(vec![]);
    }
    let file =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .with_context(|| format!("{}: not a readable Parquet file", path.display()))?
        .build()?;
    let mut rows = vec![];
    for batch in reader {
        let b = batch?;
        let int = |n: &str| -> Result<Int64Array> {
            b.column_by_name(n)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                .with_context(|| format!("{}: column '{n}' missing", path.display()))
        };
        let float = |n: &str| -> Result<Float64Array> {
            b.column_by_name(n)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned())
                .with_context(|| format!("{}: column '{n}' missing", path.display()))
        };
        let (seed, epoch, steps) = (int("seed")?, int("epoch")?, int("steps_so_far")?);
        let (mr, tr, vl, p50, p95) = (
            float("mean_reward")?,
            float("train_s")?,
            float("val_loss")?,
            float("plan_p50_s")?,
            float("plan_p95_s")?,
        );
        // Absent from files written before the column existed.
        let cpu = b
            .column_by_name("cpu_s")
            .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned());
        let retries = b
            .column_by_name("fit_retries")
            .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned());
        let unhealthy = b
            .column_by_name("fit_unhealthy")
            .and_then(|c| c.as_any().downcast_ref::<BooleanArray>().cloned());
        let get = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
        for i in 0..b.num_rows() {
            rows.push(EpochRow {
                seed: seed.value(i) as u64,
                epoch: epoch.value(i) as usize,
                mean_reward: mr.value(i),
                steps_so_far: steps.value(i) as usize,
                train_s: get(&tr, i),
                val_loss: get(&vl, i),
                plan_p50_s: get(&p50, i),
                plan_p95_s: get(&p95, i),
                cpu_s: cpu.as_ref().and_then(|c| get(c, i)),
                fit_retries: retries
                    .as_ref()
                    .and_then(|c| (!c.is_null(i)).then(|| c.value(i))),
                fit_unhealthy: unhealthy
                    .as_ref()
                    .and_then(|c| (!c.is_null(i)).then(|| c.value(i))),
            });
        }
    }
    Ok(rows)
}

/// Every epoch row of a run: the per-seed files where they exist (so that a run still in
/// progress, whose merged file is not written yet, can be read too), else the merged
/// `RUN/epochs.parquet`. The one reader of a run's statistics.
pub fn read_run_rows(run: &Path, seeds: &[u64]) -> Result<Vec<EpochRow>> {
    let mut rows = vec![];
    let mut found = false;
    for &seed in seeds {
        let path = seed_dir(run, seed).join("epochs.parquet");
        if path.exists() {
            found = true;
            rows.extend(read_epoch_rows(&path)?);
        }
    }
    if !found {
        let path = run.join("epochs.parquet");
        if !path.exists() {
            bail!("{}: no epochs.parquet (is this a loop run?)", run.display());
        }
        rows = read_epoch_rows(&path)?;
    }
    Ok(rows)
}
