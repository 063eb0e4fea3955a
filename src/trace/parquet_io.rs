//! Parquet mirror of a trace: one row per step, zstd, run metadata as key-value metadata.
//!
//! Column names follow the reference CSVs: the observation's names, the action column
//! (discrete spaces: the action *index* under the action's name, `torque` for Acrobot as in
//! those files), `reward`, `restart`; plus `episode`, `epoch_id`, `step`, `time_ns`,
//! `state_*` (the full state), `applied_<name>` (the input a discrete index applies; a box
//! action has one column per input holding the applied value), `terminated` and `truncated`
//! (set on the row of an episode's last action), `policy` and `source'.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray, UInt32Array,
    UInt64Array,
};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use super::{validate_episode, Episode, RunMeta, Trace};
use crate::system::{ActionSpace, System};

/// Prefix of our key-value metadata keys (Arrow keeps its own `ARROW:schema` beside them).
pub(crate) const META_PREFIX: &str = "mbrl.";

pub(crate) fn state_column(name: &str) -> String {
    format!("state_{name}")
}

/// The column of the input a discrete action index applies (`applied_torque`).
pub(crate) fn applied_column(name: &str) -> String {
    format!("applied_{name}")
}

/// The exact column layout of a system's trace table, in order.
pub(crate) fn arrow_schema(system: &dyn System) -> SchemaRef {
    let mut fields = vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("epoch_id", DataType::Int64, false),
        Field::new("step", DataType::UInt32, false),
        Field::new("time_ns", DataType::Int64, false),
        Field::new("restart", DataType::Boolean, false),
    ];
    let spec = system.spec();
    for n in spec.observation_names() {
        fields.push(Field::new(n, DataType::Float64, false));
    }
    for n in spec.state_names() {
        fields.push(Field::new(state_column(n), DataType::Float64, false));
    }
    match &spec.action {
        ActionSpace::Discrete { name, .. } => fields.extend([
            Field::new(name, DataType::Int64, true),
            Field::new(applied_column(name), DataType::Float64, true),
        ]),
        ActionSpace::Box { names, .. } => {
            for n in names {
                fields.push(Field::new(n, DataType::Float64, true));
            }
        }
    }
    fields.extend([
        Field::new("reward", DataType::Float64, true),
        Field::new("terminated", DataType::Boolean, true),
        Field::new("truncated", DataType::Boolean, true),
        Field::new("reset_seed", DataType::UInt64, true),
        Field::new("policy", DataType::Utf8, false),
        Field::new("source", DataType::Utf8, false),
    ]);
    Arc::new(Schema::new(fields))
}

pub(crate) struct ParquetTraceWriter {
    writer: ArrowWriter<File>,
    schema: SchemaRef,
    system: &'static dyn System,
    path: PathBuf,
}

impl ParquetTraceWriter {
    pub(crate) fn create(path: &Path, system: &'static dyn System, meta: &RunMeta) -> Result<Self> {
        let file =
            File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
        let kv = meta
            .to_map("")
            .into_iter()
            .map(|(k, v)| KeyValue::new(format!("{META_PREFIX}{k}"), v))
            .collect();
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            .set_key_value_metadata(Some(kv))
            .build();
        let schema = arrow_schema(system);
        let writer = ArrowWriter::try_new(file, schema.clone(), Some(props))
            .with_context(|| path.display().to_string())?;
        Ok(ParquetTraceWriter {
            writer,
            schema,
            system,
            path: path.to_path_buf(),
        })
    }

    pub(crate) fn write_episode(&mut self, e: &Episode, first_row: u64) -> Result<()> {
        let batch = episode_batch(self.system, &self.schema, e, first_row)?;
        self.writer
            .write(&batch)
            .with_context(|| self.path.display().to_string())
    }

    pub(crate) fn finish(mut self, content_hash: &str) -> Result<()> {
        self.writer.append_key_value_metadata(KeyValue::new(
            format!("{META_PREFIX}content_hash"),
            content_hash.to_string(),
        ));
        self.writer
            .close()
            .with_context(|| self.path.display().to_string())?;
        Ok(())
    }
}

fn episode_batch(
    system: &dyn System,
    schema: &SchemaRef,
    e: &Episode,
    first_row: u64,
) -> Result<RecordBatch> {
    let rows = e.rows();
    let spec = system.spec();
    let step_ns = spec.step_ns();
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(vec![e.index; rows])),
        Arc::new(Int64Array::from(vec![e.epoch; rows])),
        Arc::new(UInt32Array::from_iter_values(0..rows as u32)),
        Arc::new(Int64Array::from_iter_values(
            (0..rows as u64).map(|r| ((first_row + r) * step_ns) as i64),
        )),
        Arc::new(BooleanArray::from_iter((0..rows).map(|r| Some(r == 0)))),
    ];
    for j in 0..system.observation_dim() {
        columns.push(Arc::new(Float64Array::from_iter_values(
            e.observations.iter().map(|o| o[j]),
        )));
    }
    for j in 0..spec.state_dim() {
        columns.push(Arc::new(Float64Array::from_iter_values(
            e.states.iter().map(|s| s[j]),
        )));
    }
    let action = |r: usize| e.actions.get(r);
    match &spec.action {
        ActionSpace::Discrete { .. } => columns.extend([
            Arc::new(Int64Array::from_iter(
                (0..rows).map(|r| action(r).map(|a| a[0] as i64)),
            )) as ArrayRef,
            Arc::new(Float64Array::from_iter(
                (0..rows).map(|r| action(r).map(|a| spec.action.applied(a)[0])),
            )),
        ]),
        ActionSpace::Box { names, .. } => {
            for j in 0..names.len() {
                columns.push(Arc::new(Float64Array::from_iter(
                    (0..rows).map(|r| action(r).map(|a| a[j])),
                )));
            }
        }
    }
    let last_action = e.steps() - 1;
    let flag = |r: usize, value: bool| (r < e.steps()).then_some(r == last_action && value);
    columns.extend([
        Arc::new(Float64Array::from_iter(
            (0..rows).map(|r| e.rewards.get(r).copied()),
        )) as ArrayRef,
        Arc::new(BooleanArray::from_iter(
            (0..rows).map(|r| flag(r, e.terminated)),
        )),
        Arc::new(BooleanArray::from_iter(
            (0..rows).map(|r| flag(r, !e.terminated)),
        )),
        Arc::new(UInt64Array::from(vec![e.reset_seed; rows])),
        Arc::new(StringArray::from(vec![e.policy.as_str(); rows])),
        Arc::new(StringArray::from(vec![e.source.as_str(); rows])),
    ]);
    Ok(RecordBatch::try_new(schema.clone(), columns)?)
}

/// The content hash a trace Parquet records in its footer, without reading its rows.
pub fn recorded_hash(path: &Path) -> Option<String> {
    crate::guard::decoding("Parquet file", || Ok(recorded_hash_unguarded(path)))
        .ok()
        .flatten()
}

fn recorded_hash_unguarded(path: &Path) -> Option<String> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let reader = SerializedFileReader::new(File::open(path).ok()?).ok()?;
    let key = format!("{META_PREFIX}content_hash");
    reader
        .metadata()
        .file_metadata()
        .key_value_metadata()?
        .iter()
        .find(|kv| kv.key == key)
        .and_then(|kv| kv.value.clone())
}

/// Reads a trace table written by [`ParquetTraceWriter`] and checks it column by column.
pub(crate) fn read(path: &Path) -> Result<Trace> {
    crate::guard::decoding("Parquet file", || read_unguarded(path))
}

fn read_unguarded(path: &Path) -> Result<Trace> {
    let file = File::open(path).context("cannot open file")?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).context("not a readable Parquet file")?;
    let kv: std::collections::BTreeMap<String, String> = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .into_iter()
        .flatten()
        .filter_map(|kv| {
            let key = kv.key.strip_prefix(META_PREFIX)?;
            Some((key.to_string(), kv.value.clone().unwrap_or_default()))
        })
        .collect();
    if kv.is_empty() {
        bail!("not an mbrl trace: no '{META_PREFIX}*' key-value metadata");
    }
    let meta = RunMeta::from_map(&kv)?;
    let system = meta.system;
    check_columns(&builder.schema().fields, &arrow_schema(system))?;
    let reader = builder.build()?;
    let mut episodes: Vec<Episode> = Vec::new();
    let mut open: Option<Episode> = None;
    for batch in reader {
        let batch = batch.context("cannot decode row group")?;
        append_rows(system, &batch, &mut episodes, &mut open)?;
    }
    if let Some(e) = open {
        bail!(
            "episode {} has no final row (a row without action)",
            e.index
        );
    }
    for e in &episodes {
        validate_episode(system, e)?;
    }
    let trace = Trace { meta, episodes };
    if let Some(recorded) = kv.get("content_hash") {
        let actual = trace.content_hash();
        if *recorded != actual {
            bail!("content hash mismatch: file says {recorded}, data hash to {actual}");
        }
    }
    Ok(trace)
}

fn check_columns(actual: &arrow::datatypes::Fields, expected: &SchemaRef) -> Result<()> {
    let names =
        |f: &arrow::datatypes::Fields| f.iter().map(|f| f.name().clone()).collect::<Vec<_>>();
    let have = names(actual);
    let want = names(expected.fields());
    // Traces written before episodes could terminate lack the two flag columns.
    let optional = ["terminated", "truncated", "reset_seed"];
    let missing: Vec<_> = want
        .iter()
        .filter(|n| !have.contains(n) && !optional.contains(&n.as_str()))
        .collect();
    let extra: Vec<_> = have.iter().filter(|n| !want.contains(n)).collect();
    if !missing.is_empty() || !extra.is_empty() {
        bail!("wrong columns: missing {missing:?}, unexpected {extra:?}");
    }
    for f in expected.fields() {
        let Some((_, got)) = actual.find(f.name()) else {
            continue;
        };
        if got.data_type() != f.data_type() {
            bail!(
                "column '{}' has type {}, expected {}",
                f.name(),
                got.data_type(),
                f.data_type()
            );
        }
    }
    Ok(())
}

fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .with_context(|| format!("column '{name}' missing or mistyped"))
}

fn required<T: Array>(array: &T, name: &str, row: usize) -> Result<()> {
    if array.is_null(row) {
        bail!("row {row}: '{name}' is null");
    }
    Ok(())
}

fn append_rows(
    system: &dyn System,
    batch: &RecordBatch,
    episodes: &mut Vec<Episode>,
    open: &mut Option<Episode>,
) -> Result<()> {
    let episode = column::<UInt32Array>(batch, "episode")?;
    let epoch = column::<Int64Array>(batch, "epoch_id")?;
    let step = column::<UInt32Array>(batch, "step")?;
    let restart = column::<BooleanArray>(batch, "restart")?;
    let obs_cols: Vec<&Float64Array> = system
        .spec()
        .observation_names()
        .iter()
        .map(|n| column::<Float64Array>(batch, n))
        .collect::<Result<_>>()?;
    let spec = system.spec();
    let state_cols: Vec<&Float64Array> = spec
        .state_names()
        .iter()
        .map(|n| column::<Float64Array>(batch, &state_column(n)))
        .collect::<Result<_>>()?;
    let action = ActionColumns::of(batch, &spec.action)?;
    let reward = column::<Float64Array>(batch, "reward")?;
    let terminated = batch
        .column_by_name("terminated")
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>());
    let reset_seed = batch
        .column_by_name("reset_seed")
        .and_then(|c| c.as_any().downcast_ref::<UInt64Array>());
    let policy = column::<StringArray>(batch, "policy")?;
    let source = column::<StringArray>(batch, "source")?;
    for r in 0..batch.num_rows() {
        for (name, col) in [
            ("episode", episode as &dyn Array),
            ("step", step),
            ("restart", restart),
        ] {
            if col.is_null(r) {
                bail!("row {r}: '{name}' is null");
            }
        }
        let (index, row) = (episode.value(r), step.value(r) as usize);
        if restart.value(r) != (row == 0) {
            bail!("episode {index} step {row}: restart flag must be set exactly on step 0");
        }
        if row == 0 {
            if let Some(e) = open.take() {
                bail!(
                    "episode {} has no final row (a row without action)",
                    e.index
                );
            }
            required(policy, "policy", r)?;
            required(source, "source", r)?;
            *open = Some(Episode {
                index,
                epoch: epoch.value(r),
                policy: policy.value(r).to_string(),
                source: source.value(r).to_string(),
                observations: vec![],
                states: vec![],
                actions: vec![],
                rewards: vec![],
                terminated: false,
                reset_seed: reset_seed.and_then(|c| (!c.is_null(r)).then(|| c.value(r))),
            });
        }
        let e = open
            .as_mut()
            .with_context(|| format!("episode {index} step {row}: row without an episode start"))?;
        if e.index != index || e.rows() != row {
            bail!(
                "episode {index} step {row}: out of order (expected episode {} step {})",
                e.index,
                e.rows()
            );
        }
        for (n, c) in spec.observation_names().iter().zip(&obs_cols) {
            required(*c, n, r)?;
        }
        for (n, c) in spec.state_names().iter().zip(&state_cols) {
            required(*c, n, r)?;
        }
        e.observations
            .push(obs_cols.iter().map(|c| c.value(r)).collect());
        e.states
            .push(state_cols.iter().map(|c| c.value(r)).collect());
        match action.row(r) {
            None => {
                // The final row: close the episode.
                episodes.push(open.take().expect("open episode"));
            }
            Some(a) => {
                spec.action
                    .check(&a)
                    .with_context(|| format!("episode {index} step {row}"))?;
                if reward.is_null(r) {
                    bail!("episode {index} step {row}: a step with an action needs a reward");
                }
                e.actions.push(a);
                e.rewards.push(reward.value(r));
                e.terminated = terminated.is_some_and(|t| !t.is_null(r) && t.value(r));
            }
        }
    }
    Ok(())
}

/// The action columns of a batch: the index column of a discrete space, or one value column
/// per input of a box. A row without an action (null) is an episode's final row.
enum ActionColumns<'a> {
    Discrete(&'a Int64Array),
    Box(Vec<&'a Float64Array>),
}

impl<'a> ActionColumns<'a> {
    fn of(batch: &'a RecordBatch, space: &ActionSpace) -> Result<Self> {
        Ok(match space {
            ActionSpace::Discrete { name, .. } => {
                ActionColumns::Discrete(column::<Int64Array>(batch, name)?)
            }
            ActionSpace::Box { names, .. } => ActionColumns::Box(
                names
                    .iter()
                    .map(|n| column::<Float64Array>(batch, n))
                    .collect::<Result<_>>()?,
            ),
        })
    }

    fn row(&self, r: usize) -> Option<Vec<f64>> {
        match self {
            ActionColumns::Discrete(c) => (!c.is_null(r)).then(|| vec![c.value(r) as f64]),
            ActionColumns::Box(cols) => {
                (!cols[0].is_null(r)).then(|| cols.iter().map(|c| c.value(r)).collect())
            }
        }
    }
}
