//! Model-simulated futures in MCAP: one `/<system>/future` message per future, holding its
//! sampled observations over the horizon and the recorded actions it followed, tagged with
//! the model, fold, split and start position it was scored from.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use mcap::records::{MessageHeader, Record};
use serde_json::{json, Map, Value};
use sha2::{Digest, Sha256};

use super::mcap_io::{self, RUN_METADATA};
use super::schema;
use super::RunMeta;
use crate::system::{ActionSpace, System};

/// The future schema's name and text for a system.
pub fn future_schema(system: &dyn System) -> (String, String) {
    (
        schema::future_schema_name(system.name()),
        schema::text(&schema::future_schema(system.spec())),
    )
}

/// The MCAP topic of a system's futures: `/<system>/future`.
pub fn future_topic(system: &str) -> String {
    format!("/{system}/future")
}

/// One simulated future.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFuture {
    /// The model's name as on the command line (`darmdn:10`).
    pub model: String,
    /// The cross-validation fold whose model simulated it, from 0 (the loop: the epoch).
    pub fold: u32,
    /// `train`, `valid` or `test`.
    pub split: String,
    /// The recorded episode it starts from, by its index in the trace.
    pub start_episode: u32,
    /// The step of that episode it starts at; the message is logged at this step's time.
    pub start_step: u32,
    /// Which of the futures simulated from this start it is, from 0 (`future_index`).
    pub index: u32,
    /// horizon + 1 observations; the first is the recorded start.
    pub observations: Vec<Vec<f64>>,
    /// The recorded actions followed, as in [`crate::trace::Episode::actions`].
    pub actions: Vec<Vec<f64>>,
}

/// Writes a futures MCAP under a temporary name of its own (see `crate::output`): the
/// previous file of the same name stays until this one is finished and checked.
pub struct FuturesWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    pending: crate::output::Pending,
    _lock: crate::output::Lock,
    system: &'static dyn System,
    channel: u16,
    sequence: u32,
    hasher: Sha256,
}

impl FuturesWriter {
    /// Starts the futures file of `system` at `path`, with the run's metadata `meta`; it
    /// takes its real name only at [`FuturesWriter::finish`].
    pub fn create(path: &Path, system: &'static dyn System, meta: &RunMeta) -> Result<Self> {
        let pending = crate::output::Pending::begin(path)?;
        let lock = crate::output::Lock::acquire(pending.target())?;
        pending.remove_stale(|_| false);
        let (name, text) = future_schema(system);
        let (writer, channels) = mcap_io::open_writer(
            pending.temp(),
            meta,
            &[(&name, &text, &future_topic(system.name()))],
        )?;
        Ok(FuturesWriter {
            writer,
            path: path.to_path_buf(),
            pending,
            _lock: lock,
            system,
            channel: channels[0],
            sequence: 0,
            hasher: Sha256::new(),
        })
    }

    /// Appends one future as a message on the system's future topic.
    pub fn write(&mut self, f: &LoggedFuture) -> Result<()> {
        let spec = self.system.spec();
        let names = spec.observation_names();
        let observations: Map<String, Value> = names
            .iter()
            .enumerate()
            .map(|(j, n)| {
                (
                    n.to_string(),
                    json!(f.observations.iter().map(|o| o[j]).collect::<Vec<_>>()),
                )
            })
            .collect();
        let time_ns = u64::from(f.start_step) * spec.step_ns();
        let actions: Vec<Value> = f
            .actions
            .iter()
            .map(|a| match spec.action {
                ActionSpace::Discrete { .. } => json!(a[0] as u64),
                ActionSpace::Box { .. } => json!(a),
            })
            .collect();
        let message = json!({
            "source": format!("model:{}", f.model),
            "model": f.model,
            "fold": f.fold,
            "split": f.split,
            "start_episode": f.start_episode,
            "start_step": f.start_step,
            "future_index": f.index,
            "horizon": f.actions.len(),
            "time_ns": time_ns,
            "observations": observations,
            "actions": actions,
        });
        let data = serde_json::to_vec(&message)?;
        self.hasher.update(&data);
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: self.channel,
                    sequence: self.sequence,
                    log_time: time_ns,
                    publish_time: time_ns,
                },
                &data,
            )
            .with_context(|| self.path.display().to_string())?;
        self.sequence = self.sequence.wrapping_add(1);
        Ok(())
    }

    /// Flushes what is written so far (a killed evaluation leaves a `.partial` whose prefix
    /// reads).
    pub fn flush(&mut self) -> Result<()> {
        self.writer
            .flush()
            .with_context(|| self.path.display().to_string())
    }

    /// Closes the file, checks that it reads back and moves it into place, replacing the
    /// previous file of its name.
    pub fn finish(self) -> Result<()> {
        let hash: String = self
            .hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        mcap_io::finish_writer(self.writer, self.pending.temp(), &hash)?;
        mcap_io::verify(self.pending.temp()).with_context(|| {
            format!(
                "{}: the finished file does not read back",
                self.path.display()
            )
        })?;
        self.pending.commit()?;
        Ok(())
    }
}

fn get<'a>(v: &'a Value, k: &str) -> Result<&'a Value> {
    v.get(k)
        .with_context(|| format!("future message lacks '{k}'"))
}
fn get_u32(v: &Value, k: &str) -> Result<u32> {
    get(v, k)?
        .as_u64()
        .map(|x| x as u32)
        .with_context(|| format!("'{k}' is not a non-negative integer"))
}
fn get_str(v: &Value, k: &str) -> Result<String> {
    Ok(get(v, k)?
        .as_str()
        .with_context(|| format!("'{k}' is not a string"))?
        .to_string())
}

fn parse_future(system: &dyn System, v: &Value) -> Result<LoggedFuture> {
    let obs = get(v, "observations")?;
    let spec = system.spec();
    let columns: Vec<Vec<f64>> = spec
        .observation_names()
        .iter()
        .map(|n| {
            obs.get(n)
                .and_then(Value::as_array)
                .with_context(|| format!("observations lack '{n}'"))?
                .iter()
                .map(|x| {
                    x.as_f64()
                        .with_context(|| format!("'{n}' holds a non-number"))
                })
                .collect::<Result<Vec<f64>>>()
        })
        .collect::<Result<_>>()?;
    let rows = columns[0].len();
    if columns.iter().any(|c| c.len() != rows) {
        bail!("observation arrays differ in length");
    }
    let actions: Vec<Vec<f64>> = get(v, "actions")?
        .as_array()
        .context("'actions' is not an array")?
        .iter()
        .map(|a| {
            let action = match &spec.action {
                ActionSpace::Discrete { .. } => {
                    vec![a.as_u64().context("action is not an integer")? as f64]
                }
                ActionSpace::Box { .. } => a
                    .as_array()
                    .context("action is not an array")?
                    .iter()
                    .map(|x| x.as_f64().context("action holds a non-number"))
                    .collect::<Result<_>>()?,
            };
            spec.action.check(&action)?;
            Ok(action)
        })
        .collect::<Result<_>>()?;
    if actions.len() + 1 != rows {
        bail!("{} actions for {rows} observations", actions.len());
    }
    Ok(LoggedFuture {
        model: get_str(v, "model")?,
        fold: get_u32(v, "fold")?,
        split: get_str(v, "split")?,
        start_episode: get_u32(v, "start_episode")?,
        start_step: get_u32(v, "start_step")?,
        index: get_u32(v, "future_index")?,
        observations: (0..rows)
            .map(|r| columns.iter().map(|c| c[r]).collect())
            .collect(),
        actions,
    })
}

/// Reads every future of a futures file; returns the run metadata too.
pub fn read(path: &Path) -> Result<(RunMeta, Vec<LoggedFuture>)> {
    crate::guard::decoding("futures MCAP", || read_unguarded(path))
}

fn read_unguarded(path: &Path) -> Result<(RunMeta, Vec<LoggedFuture>)> {
    read_inner(path).with_context(|| path.display().to_string())
}

fn read_inner(path: &Path) -> Result<(RunMeta, Vec<LoggedFuture>)> {
    let buf = std::fs::read(path).context("cannot read file")?;
    if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
        bail!("not an MCAP file (bad magic bytes)");
    }
    let stream = mcap_io::Records::new(&buf);
    let mut meta = None;
    let mut schemas = BTreeMap::new();
    let mut channel = None;
    let mut futures = vec![];
    let mut finished = false;
    for record in stream {
        match record.context("corrupt or truncated MCAP")? {
            Record::Metadata(m) if m.name == RUN_METADATA => {
                // A logged or bridged system is known from the spec the metadata carries.
                meta = Some(RunMeta::from_map(&m.metadata)?)
            }
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let m: &RunMeta = match &meta {
                    Some(m) => m,
                    None => {
                        // Channels may precede the metadata; remember them by topic suffix.
                        if c.topic.ends_with("/future") {
                            channel = Some((c.id, c.schema_id));
                        }
                        continue;
                    }
                };
                if c.topic == future_topic(m.system.name()) {
                    channel = Some((c.id, c.schema_id));
                }
            }
            Record::Message { header, data } => {
                let m = meta
                    .as_ref()
                    .context("not an mbrl futures file: no 'mbrl.run' metadata")?;
                let system = m.system;
                let (id, schema) =
                    channel.context("not an mbrl futures file: no future channel")?;
                let expected = schema::future_schema_name(m.system.name());
                if schemas.get(&schema) != Some(&expected) {
                    bail!(
                        "future channel uses schema {:?}, expected '{expected}'",
                        schemas.get(&schema)
                    );
                }
                if header.channel_id == id {
                    let v: Value =
                        serde_json::from_slice(&data).context("future message is not JSON")?;
                    futures.push(parse_future(system, &v)?);
                }
            }
            Record::Footer(_) => finished = true,
            _ => {}
        }
    }
    if !finished {
        bail!("truncated MCAP: the writer did not finish (no footer)");
    }
    let meta = meta.context("not an mbrl futures file: no 'mbrl.run' metadata")?;
    if channel.is_none() {
        bail!(
            "not an mbrl futures file: no '{}' channel",
            future_topic(meta.system.name())
        );
    }
    Ok((meta, futures))
}
