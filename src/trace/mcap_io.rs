//! MCAP storage of traces: JSON messages under JSON Schemas generated from the system's
//! specification (see [`super::schema`]; `schemas/` holds copies).
//!
//! Topics: `/<system>/step` (one message per row) and `/<system>/episode` (one summary per
//! finished episode, written after its steps, which is what marks an episode complete when a
//! truncated file is recovered). Run metadata goes into a `mbrl.run` metadata record at the
//! start, the content hash into `mbrl.run_end` at the end.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use mcap::records::{MessageHeader, Metadata, Record};
use serde_json::{json, Map, Value};

use super::schema::{self, EPISODE_SCHEMA_NAME};
use super::{validate_episode, Episode, ReadMode, RunMeta, Trace};
use crate::system::{ActionSpace, System};

pub(crate) const PROFILE: &str = "mbrl";
pub(crate) const RUN_METADATA: &str = "mbrl.run";
pub(crate) const RUN_END_METADATA: &str = "mbrl.run_end";

/// The step schema's name and text for a system.
pub(crate) fn step_schema(system: &dyn System) -> (String, String) {
    (
        schema::step_schema_name(system.name()),
        schema::text(&schema::step_schema(system.spec())),
    )
}

/// An action as a message field: the index of a discrete space, the named inputs of a box.
pub(crate) fn action_json(space: &ActionSpace, action: &[f64]) -> Value {
    match space {
        ActionSpace::Discrete { .. } => json!(action[0] as u64),
        ActionSpace::Box { names, .. } => {
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            named(&names, action)
        }
    }
}

/// Reads an action field back (the inverse of [`action_json`]), checked against the space.
pub(crate) fn action_from_json(space: &ActionSpace, v: &Value) -> Result<Vec<f64>> {
    let action = match space {
        ActionSpace::Discrete { .. } => vec![v
            .as_u64()
            .with_context(|| format!("action {v} is not a valid action index"))?
            as f64],
        ActionSpace::Box { names, .. } => {
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            values_named(v, &names).context("action")?
        }
    };
    space.check(&action)?;
    Ok(action)
}

pub(crate) fn step_topic(system: &str) -> String {
    format!("/{system}/step")
}
pub(crate) fn episode_topic(system: &str) -> String {
    format!("/{system}/episode")
}

/// Creates an MCAP file with one JSON channel per (schema name, schema text, topic) and the
/// run's `mbrl.run` metadata record; returns the writer and the channel ids in order.
pub(crate) fn open_writer(
    path: &Path,
    meta: &RunMeta,
    channels: &[(&str, &str, &str)],
) -> Result<(mcap::Writer<BufWriter<File>>, Vec<u16>)> {
    let ctx = || path.display().to_string();
    let file = File::create(path).with_context(|| format!("{}: cannot create", ctx()))?;
    // One compression thread: the output must not depend on the machine's core count.
    let mut writer = mcap::WriteOptions::new()
        .profile(PROFILE)
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(BufWriter::new(file))
        .with_context(ctx)?;
    let no_metadata = BTreeMap::new();
    let mut ids = vec![];
    for (name, text, topic) in channels {
        let schema = writer
            .add_schema(name, "jsonschema", text.as_bytes())
            .with_context(ctx)?;
        ids.push(
            writer
                .add_channel(schema, topic, "json", &no_metadata)
                .with_context(ctx)?,
        );
    }
    writer
        .write_metadata(&Metadata {
            name: RUN_METADATA.into(),
            metadata: meta.to_map(""),
        })
        .with_context(ctx)?;
    writer.flush().with_context(ctx)?;
    Ok((writer, ids))
}

/// Writes the `mbrl.run_end` record, the summary and the footer, then makes the summary
/// byte-stable.
pub(crate) fn finish_writer(
    mut writer: mcap::Writer<BufWriter<File>>,
    path: &Path,
    content_hash: &str,
) -> Result<()> {
    let ctx = || path.display().to_string();
    let mut end = BTreeMap::new();
    end.insert("content_hash".to_string(), content_hash.to_string());
    writer
        .write_metadata(&Metadata {
            name: RUN_END_METADATA.into(),
            metadata: end,
        })
        .with_context(ctx)?;
    writer.finish().with_context(ctx)?;
    drop(writer);
    canonicalize_summary(path).with_context(ctx)
}

pub(crate) struct McapTraceWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    system: &'static dyn System,
    step_channel: u16,
    episode_channel: u16,
    sequence: u32,
}

impl McapTraceWriter {
    pub(crate) fn create(path: &Path, system: &'static dyn System, meta: &RunMeta) -> Result<Self> {
        let (step_name, step_text) = step_schema(system);
        let episode_text = schema::text(&schema::episode_schema());
        let (writer, channels) = open_writer(
            path,
            meta,
            &[
                (&step_name, &step_text, &step_topic(system.name())),
                (
                    EPISODE_SCHEMA_NAME,
                    &episode_text,
                    &episode_topic(system.name()),
                ),
            ],
        )?;
        Ok(McapTraceWriter {
            writer,
            path: path.to_path_buf(),
            system,
            step_channel: channels[0],
            episode_channel: channels[1],
            sequence: 0,
        })
    }

    fn publish(&mut self, channel_id: u16, log_time: u64, message: &Value) -> Result<()> {
        let data = serde_json::to_vec(message)?;
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time,
                    publish_time: log_time,
                },
                &data,
            )
            .with_context(|| self.path.display().to_string())?;
        self.sequence = self.sequence.wrapping_add(1);
        Ok(())
    }

    /// Writes the episode's rows and its summary, then flushes so the episode survives a kill.
    pub(crate) fn write_episode(&mut self, e: &Episode, first_row: u64) -> Result<()> {
        let spec = self.system.spec();
        let step_ns = spec.step_ns();
        let names = spec.observation_names();
        let state_names = spec.state_names();
        for row in 0..e.rows() {
            let time_ns = (first_row + row as u64) * step_ns;
            let action = e.actions.get(row);
            let flag = |value: bool| action.map(|_| row + 1 == e.steps() && value);
            let message = json!({
                "episode": e.index,
                "epoch": e.epoch,
                "step": row,
                "time_ns": time_ns,
                "restart": row == 0,
                "observation": named(&names, &e.observations[row]),
                "state": named(&state_names, &e.states[row]),
                "action": action.map(|a| action_json(&spec.action, a)),
                "applied": action.map(|a| named(&spec.action.names(), &spec.action.applied(a))),
                "reward": e.rewards.get(row),
                "terminated": flag(e.terminated),
                "truncated": flag(!e.terminated),
                "policy": e.policy,
                "source": e.source,
            });
            self.publish(self.step_channel, time_ns, &message)?;
        }
        let last_time_ns = (first_row + e.rows() as u64 - 1) * step_ns;
        let summary = json!({
            "episode": e.index,
            "epoch": e.epoch,
            "steps": e.steps(),
            "policy": e.policy,
            "source": e.source,
            "total_reward": e.rewards.iter().sum::<f64>(),
            "mean_reward": e.mean_reward(),
            "first_time_ns": first_row * step_ns,
            "last_time_ns": last_time_ns,
            "terminated": e.terminated,
            "reset_seed": e.reset_seed,
        });
        self.publish(self.episode_channel, last_time_ns, &summary)?;
        self.writer
            .flush()
            .with_context(|| self.path.display().to_string())
    }

    pub(crate) fn finish(self, content_hash: &str) -> Result<()> {
        finish_writer(self.writer, &self.path, content_hash)
    }
}

/// Sorts the summary section's schema and channel records by id and refreshes its CRC.
///
/// The mcap crate writes those records in `HashMap` order, which changes from process to
/// process; sorting them in place (each group keeps its size, so every offset stays valid)
/// makes the same data give the same bytes.
fn canonicalize_summary(path: &Path) -> Result<()> {
    const FOOTER_LEN: usize = 1 + 8 + 20;
    let mut bytes = std::fs::read(path)?;
    let magic = mcap::MAGIC.len();
    let footer = bytes
        .len()
        .checked_sub(magic + FOOTER_LEN)
        .filter(|&f| bytes[f] == mcap::records::op::FOOTER)
        .context("finished MCAP has no footer")?;
    let u64_at =
        |b: &[u8], at: usize| u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"));
    let summary_start = u64_at(&bytes, footer + 9) as usize;
    if summary_start == 0 {
        return Ok(());
    }
    // (start, end) of every record in the summary section, with its opcode.
    let mut records = vec![];
    let mut at = summary_start;
    while at < footer {
        let len = u64_at(&bytes, at + 1) as usize;
        records.push((bytes[at], at, at + 9 + len));
        at += 9 + len;
    }
    let mut i = 0;
    while i < records.len() {
        let op = records[i].0;
        let run_end = records[i..]
            .iter()
            .position(|r| r.0 != op)
            .map_or(records.len(), |n| i + n);
        if op == mcap::records::op::SCHEMA || op == mcap::records::op::CHANNEL {
            let (start, end) = (records[i].1, records[run_end - 1].2);
            let mut group: Vec<&[u8]> = records[i..run_end]
                .iter()
                .map(|&(_, s, e)| &bytes[s..e])
                .collect();
            group.sort_by_key(|r| u16::from_le_bytes([r[9], r[10]]));
            let sorted = group.concat();
            bytes[start..end].copy_from_slice(&sorted);
        }
        i = run_end;
    }
    let crc_end = footer + 1 + 8 + 16;
    let crc = crc32fast::hash(&bytes[summary_start..crc_end]);
    bytes[crc_end..crc_end + 4].copy_from_slice(&crc.to_le_bytes());
    std::fs::write(path, bytes)?;
    Ok(())
}

fn named(names: &[&str], values: &[f64]) -> Value {
    let map: Map<String, Value> = names
        .iter()
        .zip(values)
        .map(|(n, v)| (n.to_string(), json!(v)))
        .collect();
    Value::Object(map)
}

/// Episode under construction while reading step messages.
struct PendingEpisode {
    episode: Episode,
    /// Row index expected next: rows must arrive in order, without gaps.
    next_row: usize,
    has_final_row: bool,
}

/// Every record of an MCAP file held in memory, chunks unpacked and their CRCs checked, the
/// end magic optional (a killed writer's file has none).
///
/// Damaged files must give errors, so two things are done here rather than by the mcap
/// crate's `ChunkFlattener` (both found by `tests/all/fuzz_readers.rs`): every length is bounded
/// by what the file could hold ([`record_limit`]; a damaged length field made the crate try
/// to allocate exabytes and abort), and chunks are decompressed in one bounded call of the
/// `zstd` crate (the crate's streaming decompressor loops forever on some damaged chunks).
/// The mcap crate still frames the file and parses every record.
pub(crate) struct Records<'a> {
    buf: &'a [u8],
    at: usize,
    reader: mcap::sans_io::LinearReader,
    /// Records of the last chunk not yet handed out.
    unpacked: std::collections::VecDeque<Record<'static>>,
    done: bool,
}

/// The longest chunk content a file of `file_len` bytes may unpack to: 64 times the file
/// (zstd seldom compresses our JSON messages more), and never less than 16 MiB.
pub(crate) fn record_limit(file_len: usize) -> usize {
    file_len.saturating_mul(64).max(16 << 20)
}

impl<'a> Records<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self::with_options(buf, false)
    }

    /// `finished`: the file must end with its magic bytes, and its data-section and summary
    /// CRCs must match (a file its writer has just finished).
    fn with_options(buf: &'a [u8], finished: bool) -> Self {
        use mcap::sans_io::{LinearReader, LinearReaderOptions};
        Records {
            buf,
            at: 0,
            reader: LinearReader::new_with_options(
                LinearReaderOptions::default()
                    .with_skip_end_magic(!finished)
                    .with_validate_data_section_crc(finished)
                    .with_validate_summary_section_crc(finished)
                    .with_emit_chunks(true)
                    .with_record_length_limit(buf.len()),
            ),
            unpacked: Default::default(),
            done: false,
        }
    }

    /// The records inside one chunk, or why it is damaged.
    fn unpack(&mut self, header: &mcap::records::ChunkHeader, data: &[u8]) -> mcap::McapResult<()> {
        use mcap::McapError;
        let size = usize::try_from(header.uncompressed_size)
            .ok()
            .filter(|&n| n <= record_limit(self.buf.len()))
            .ok_or(McapError::ChunkTooLarge(header.uncompressed_size))?;
        let content = match header.compression.as_str() {
            "" => data.to_vec(),
            "zstd" => zstd::bulk::decompress(data, size)
                .map_err(|e| McapError::DecompressionError(e.to_string()))?,
            other => return Err(McapError::UnsupportedCompression(other.to_string())),
        };
        if content.len() != size {
            return Err(McapError::UnexpectedEoc);
        }
        if header.uncompressed_crc != 0 {
            let calculated = crc32fast::hash(&content);
            if calculated != header.uncompressed_crc {
                return Err(McapError::BadChunkCrc {
                    saved: header.uncompressed_crc,
                    calculated,
                });
            }
        }
        // Records inside a chunk: opcode, u64 length, body.
        let mut at = 0;
        while at < content.len() {
            let head = content.get(at..at + 9).ok_or(McapError::UnexpectedEoc)?;
            let opcode = head[0];
            let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
            let body = usize::try_from(len)
                .ok()
                .and_then(|n| content.get(at + 9..(at + 9).checked_add(n)?))
                .ok_or(McapError::RecordTooLarge { opcode, len })?;
            self.unpacked
                .push_back(mcap::parse_record(opcode, body)?.into_owned());
            at += 9 + body.len();
        }
        Ok(())
    }
}

impl Iterator for Records<'_> {
    type Item = mcap::McapResult<Record<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        use mcap::sans_io::LinearReadEvent;
        loop {
            if let Some(record) = self.unpacked.pop_front() {
                return Some(Ok(record));
            }
            if self.done {
                return None;
            }
            let record = match self.reader.next_event() {
                None => {
                    self.done = true;
                    return None;
                }
                Some(Err(e)) => Err(e),
                Some(Ok(LinearReadEvent::ReadRequest(n))) => {
                    let k = n.min(self.buf.len() - self.at);
                    let dst = self.reader.insert(n);
                    dst[..k].copy_from_slice(&self.buf[self.at..self.at + k]);
                    self.at += k;
                    self.reader.notify_read(k);
                    continue;
                }
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    mcap::parse_record(opcode, data).map(Record::into_owned)
                }
            };
            let result = match record {
                Ok(Record::Chunk { header, data }) => self.unpack(&header, &data).map(|()| None),
                Ok(other) => Ok(Some(other)),
                Err(e) => Err(e),
            };
            match result {
                Ok(Some(record)) => return Some(Ok(record)),
                Ok(None) => continue,
                Err(e) => {
                    // Records of the chunk before the damage are not handed out: a chunk
                    // is one unit of the writer's flushes.
                    self.unpacked.clear();
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

/// Checks a finished MCAP file as its readers will see it: magic bytes at both ends, every
/// record parses, the chunk, data-section and summary CRCs match, and there is a summary.
pub(crate) fn verify(path: &Path) -> Result<()> {
    let bytes = std::fs::read(path).context("cannot read back")?;
    let mut footer = false;
    for record in Records::with_options(&bytes, true) {
        footer |= matches!(record.context("damaged MCAP")?, Record::Footer(_));
    }
    if !footer {
        bail!("MCAP has no footer");
    }
    if mcap::Summary::read(&bytes)
        .context("damaged MCAP summary")?
        .is_none()
    {
        bail!("MCAP has no summary section");
    }
    Ok(())
}

/// The content hash a finished trace MCAP records in its `mbrl.run_end` record, found
/// through the summary's metadata index without reading the messages.
pub(crate) fn recorded_hash(path: &Path) -> Option<String> {
    crate::guard::decoding("MCAP file", || Ok(recorded_hash_unguarded(path)))
        .ok()
        .flatten()
}

fn recorded_hash_unguarded(path: &Path) -> Option<String> {
    let bytes = std::fs::read(path).ok()?;
    let summary = mcap::Summary::read(&bytes).ok()??;
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == RUN_END_METADATA)?;
    let record = mcap::read::metadata(&bytes, index).ok()?;
    record.metadata.get("content_hash").cloned()
}

/// Reads a trace written by [`McapTraceWriter`]. In `Strict` mode any damage is an error; in
/// `Recover` mode the complete episodes before the damage are returned.
pub(crate) fn read(path: &Path, mode: ReadMode) -> Result<Trace> {
    crate::guard::decoding("MCAP file", || read_unguarded(path, mode))
}

fn read_unguarded(path: &Path, mode: ReadMode) -> Result<Trace> {
    let buf = std::fs::read(path).context("cannot read file")?;
    if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
        bail!("not an MCAP file (bad magic bytes)");
    }
    let mut reader = TraceReader::default();
    let mut damage = None;
    for record in Records::new(&buf) {
        match record {
            Ok(record) => reader.take(record)?,
            Err(e) => {
                damage = Some(e);
                break;
            }
        }
    }
    let complete = damage.is_none() && reader.saw_footer;
    if !complete && mode == ReadMode::Strict {
        let why = match damage {
            Some(e) => format!("corrupt or truncated MCAP ({e})"),
            None => "truncated MCAP: the writer did not finish (no footer)".to_string(),
        };
        bail!(
            "{why}; {} complete episode(s) are recoverable with --recover",
            reader.episodes.len()
        );
    }
    // A writer that failed midway still closes the file (the mcap crate finishes it on
    // drop), but without the `mbrl.run_end` record: that is an unfinished trace too.
    let finished = complete && reader.content_hash.is_some();
    if complete && !finished && mode == ReadMode::Strict {
        bail!(
            "unfinished trace: the writer stopped before its '{RUN_END_METADATA}' record; {} complete episode(s) are recoverable with --recover",
            reader.episodes.len()
        );
    }
    reader.into_trace(finished)
}

#[derive(Default)]
struct TraceReader {
    meta: Option<RunMeta>,
    system: Option<&'static dyn System>,
    content_hash: Option<String>,
    /// schema id → schema name
    schemas: BTreeMap<u16, String>,
    /// channel id → (topic, schema id, message encoding)
    channels: BTreeMap<u16, (String, u16, String)>,
    channels_resolved: bool,
    step_channel: Option<u16>,
    episode_channel: Option<u16>,
    pending: Option<PendingEpisode>,
    episodes: Vec<Episode>,
    saw_footer: bool,
}

impl TraceReader {
    fn take(&mut self, record: Record<'_>) -> Result<()> {
        match record {
            Record::Metadata(m) if m.name == RUN_METADATA => {
                let meta = RunMeta::from_map(&m.metadata)?;
                self.system = Some(meta.system);
                self.meta = Some(meta);
            }
            Record::Metadata(m) if m.name == RUN_END_METADATA => {
                self.content_hash = m.metadata.get("content_hash").cloned();
            }
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                self.channels.insert(
                    c.id,
                    (c.topic.clone(), c.schema_id, c.message_encoding.clone()),
                );
            }
            Record::Message { header, data } => self.take_message(header.channel_id, &data)?,
            Record::Footer(_) => self.saw_footer = true,
            _ => {}
        }
        Ok(())
    }

    /// Channels may precede the run metadata in the file, so they are matched to the
    /// system's topics only when the first message arrives.
    fn resolve_channels(&mut self) -> Result<()> {
        let system = self.system.ok_or_else(|| {
            anyhow!("not an mbrl trace: no '{RUN_METADATA}' metadata before the messages")
        })?;
        let expected = schema::step_schema_name(system.name());
        for (id, (topic, schema, encoding)) in &self.channels {
            let schema = self.schemas.get(schema).map(String::as_str).unwrap_or("");
            if *topic == step_topic(system.name()) {
                if schema != expected || encoding != "json" {
                    bail!("channel {topic} uses schema '{schema}' ({encoding}), expected '{expected}' (json)");
                }
                self.step_channel = Some(*id);
            } else if *topic == episode_topic(system.name()) {
                if schema != EPISODE_SCHEMA_NAME || encoding != "json" {
                    bail!("channel {topic} uses schema '{schema}' ({encoding}), expected '{EPISODE_SCHEMA_NAME}' (json)");
                }
                self.episode_channel = Some(*id);
            }
        }
        if self.step_channel.is_none() {
            bail!(
                "not an mbrl trace of {}: no '{}' channel with schema {expected}",
                system.name(),
                step_topic(system.name())
            );
        }
        self.channels_resolved = true;
        Ok(())
    }

    fn take_message(&mut self, channel: u16, data: &[u8]) -> Result<()> {
        if !self.channels_resolved {
            self.resolve_channels()?;
        }
        if Some(channel) == self.step_channel {
            let v: Value = serde_json::from_slice(data).context("step message is not JSON")?;
            self.take_step(&v)
        } else if Some(channel) == self.episode_channel {
            let v: Value = serde_json::from_slice(data).context("episode message is not JSON")?;
            self.take_episode_end(&v)
        } else {
            Ok(())
        }
    }

    fn take_step(&mut self, v: &Value) -> Result<()> {
        let system = self.system.expect("channels precede messages");
        let episode = field_u64(v, "episode")? as u32;
        let row = field_u64(v, "step")? as usize;
        let ctx = || format!("episode {episode} step {row}");
        if row == 0 {
            if let Some(p) = &self.pending {
                bail!(
                    "episode {} has no summary message before episode {episode} starts",
                    p.episode.index
                );
            }
            self.pending = Some(PendingEpisode {
                episode: Episode {
                    index: episode,
                    epoch: field(v, "epoch")?
                        .as_i64()
                        .context("'epoch' is not an integer")?,
                    policy: field_str(v, "policy")?,
                    source: field_str(v, "source")?,
                    observations: vec![],
                    states: vec![],
                    actions: vec![],
                    rewards: vec![],
                    terminated: false,
                    reset_seed: None,
                },
                next_row: 0,
                has_final_row: false,
            });
        }
        let pending = self
            .pending
            .as_mut()
            .with_context(|| format!("{}: row without an episode start", ctx()))?;
        if pending.episode.index != episode || pending.next_row != row || pending.has_final_row {
            bail!(
                "{}: out of order (expected episode {} step {})",
                ctx(),
                pending.episode.index,
                pending.next_row
            );
        }
        let spec = system.spec();
        let obs = values_named(field(v, "observation")?, &spec.observation_names())
            .with_context(|| format!("{}: observation", ctx()))?;
        let state = values_named(field(v, "state")?, &spec.state_names())
            .with_context(|| format!("{}: state", ctx()))?;
        pending.episode.observations.push(obs);
        pending.episode.states.push(state);
        match field(v, "action")? {
            Value::Null => pending.has_final_row = true,
            a => {
                let action = action_from_json(&spec.action, a).with_context(ctx)?;
                let reward = field(v, "reward")?.as_f64().with_context(|| {
                    format!("{}: a step with an action needs a numeric reward", ctx())
                })?;
                pending.episode.actions.push(action);
                pending.episode.rewards.push(reward);
                // Older traces have no flags: their episodes never terminated.
                pending.episode.terminated = v
                    .get("terminated")
                    .and_then(Value::as_bool)
                    .unwrap_or(false);
            }
        }
        pending.next_row += 1;
        Ok(())
    }

    fn take_episode_end(&mut self, v: &Value) -> Result<()> {
        let system = self.system.expect("channels precede messages");
        let index = field_u64(v, "episode")? as u32;
        let pending = self
            .pending
            .take()
            .with_context(|| format!("summary of episode {index} without its steps"))?;
        if pending.episode.index != index || !pending.has_final_row {
            bail!("summary of episode {index} arrived before the episode's final row");
        }
        let mut pending = pending;
        pending.episode.reset_seed = v.get("reset_seed").and_then(Value::as_u64);
        validate_episode(system, &pending.episode)?;
        self.episodes.push(pending.episode);
        Ok(())
    }

    fn into_trace(self, complete: bool) -> Result<Trace> {
        let meta = self
            .meta
            .ok_or_else(|| anyhow!("not an mbrl trace: no '{RUN_METADATA}' metadata record"))?;
        if self.step_channel.is_none() {
            bail!(
                "not an mbrl trace: no '{}' channel with schema mbrl.{}.Step",
                step_topic(meta.system.name()),
                meta.system.name()
            );
        }
        let trace = Trace {
            meta,
            episodes: self.episodes,
        };
        if complete {
            if self.pending.is_some() {
                bail!("the last episode has no summary message");
            }
            let recorded = self
                .content_hash
                .ok_or_else(|| anyhow!("no '{RUN_END_METADATA}' metadata with the content hash"))?;
            let actual = trace.content_hash();
            if recorded != actual {
                bail!("content hash mismatch: file says {recorded}, data hash to {actual}");
            }
        }
        Ok(trace)
    }
}

fn field<'a>(v: &'a Value, name: &str) -> Result<&'a Value> {
    v.get(name)
        .with_context(|| format!("message lacks field '{name}'"))
}
fn field_u64(v: &Value, name: &str) -> Result<u64> {
    field(v, name)?
        .as_u64()
        .with_context(|| format!("field '{name}' is not a non-negative integer"))
}
fn field_str(v: &Value, name: &str) -> Result<String> {
    Ok(field(v, name)?
        .as_str()
        .with_context(|| format!("field '{name}' is not a string"))?
        .to_string())
}
fn values_named(v: &Value, names: &[&str]) -> Result<Vec<f64>> {
    let obj = v.as_object().context("not an object")?;
    if obj.len() != names.len() {
        bail!(
            "has fields {:?}, expected {:?}",
            obj.keys().collect::<Vec<_>>(),
            names
        );
    }
    names
        .iter()
        .map(|n| {
            obj.get(*n)
                .and_then(Value::as_f64)
                .with_context(|| format!("'{n}' missing or not a number"))
        })
        .collect()
}
