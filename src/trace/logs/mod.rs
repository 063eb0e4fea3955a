//! A user's own MCAP logs as traces: `inspect-mcap` lists what a log holds (topics, schemas,
//! encodings, counts, rates, field paths), and `import-mcap` maps it through a log spec
//! ([`spec`]) onto the time grid of a logged system (`align`) and writes a normal trace.
//!
//! Messages are decoded by their MCAP message encoding (`decode`: JSON, protobuf, ROS 2
//! CDR); another encoding is refused with one line naming the topic.

pub(crate) mod align;
pub(crate) mod decode;
pub(crate) mod fields;
pub mod spec;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use mcap::records::Record;
use serde_json::Value;

use self::align::{Boundaries, Series};
use self::spec::{Checked, Reward, TimeBase};
use super::mcap_io::Records;
use super::{Episode, RunMeta, Trace, SOURCE_REAL};
use crate::system::logged;

/// One MCAP channel of a log, with the schema it declares.
pub struct Channel {
    /// The topic its messages are published on (several channels may share one).
    pub topic: String,
    /// How its messages are encoded (`json`, `protobuf`, `cdr`, …).
    pub message_encoding: String,
    /// The schema's name (a message type); empty when the channel has no schema.
    pub schema_name: String,
    /// How the schema is written (`protobuf`, `ros2msg`, …); empty without a schema.
    pub schema_encoding: String,
    /// The schema itself (a protobuf descriptor set, a ROS 2 message definition, …).
    pub schema_data: Vec<u8>,
}

/// One MCAP message of a log, undecoded.
pub struct Message {
    /// Id of the channel it was published on (a key of [`Log::channels`]).
    pub channel: u16,
    /// The time it was logged, in nanoseconds.
    pub log_time: u64,
    /// The time it was published, in nanoseconds.
    pub publish_time: u64,
    /// The encoded message, as the channel's `message_encoding` writes it.
    pub data: Vec<u8>,
}

/// A whole log in memory (micro-data logs are small).
pub struct Log {
    /// The channels, by id.
    pub channels: BTreeMap<u16, Channel>,
    /// Every message, in file order.
    pub messages: Vec<Message>,
}

/// Reads a whole MCAP file into memory; an error for a file that is not MCAP or is corrupt,
/// or whose messages name a channel it never declares.
pub fn read_log(path: &Path) -> Result<Log> {
    crate::guard::decoding("MCAP file", || {
        let buf = std::fs::read(path).context("cannot read file")?;
        if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
            bail!("not an MCAP file (bad magic bytes)");
        }
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        let mut log = Log {
            channels: BTreeMap::new(),
            messages: vec![],
        };
        for record in Records::new(&buf) {
            match record.map_err(|e| anyhow::anyhow!("corrupt or truncated MCAP ({e})"))? {
                Record::Schema { header, data } => {
                    schemas.insert(
                        header.id,
                        (
                            header.name.clone(),
                            header.encoding.clone(),
                            data.into_owned(),
                        ),
                    );
                }
                Record::Channel(c) => {
                    let (schema_name, schema_encoding, schema_data) =
                        schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    log.channels.insert(
                        c.id,
                        Channel {
                            topic: c.topic.clone(),
                            message_encoding: c.message_encoding.clone(),
                            schema_name,
                            schema_encoding,
                            schema_data,
                        },
                    );
                }
                Record::Message { header, data } => {
                    if !log.channels.contains_key(&header.channel_id) {
                        bail!(
                            "a message refers to channel {}, which the log never declares",
                            header.channel_id
                        );
                    }
                    log.messages.push(Message {
                        channel: header.channel_id,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                    });
                }
                _ => {}
            }
        }
        Ok(log)
    })
}

impl Log {
    fn topics(&self) -> Vec<&str> {
        let mut t: Vec<&str> = self.channels.values().map(|c| c.topic.as_str()).collect();
        t.sort_unstable();
        t.dedup();
        t
    }

    /// Every message of `topic`, decoded, with its time on `base`, sorted by that time.
    fn decoded(&self, topic: &str, base: TimeBase) -> Result<Vec<(u64, Value)>> {
        let ids: Vec<u16> = self
            .channels
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .collect();
        if ids.is_empty() {
            bail!(
                "topic '{topic}' is not in the log (topics: {})",
                self.topics().join(", ")
            );
        }
        let mut decoders = BTreeMap::new();
        for id in &ids {
            let d = decode::Decoder::for_channel(&self.channels[id])
                .with_context(|| format!("topic '{topic}'"))?;
            decoders.insert(*id, d);
        }
        let mut out = vec![];
        for m in self.messages.iter().filter(|m| ids.contains(&m.channel)) {
            let t = match base {
                TimeBase::Log => m.log_time,
                TimeBase::Publish => m.publish_time,
            };
            let v = decoders[&m.channel].decode(&m.data).with_context(|| {
                format!("topic '{topic}', message at log time {} ns", m.log_time)
            })?;
            out.push((t, v));
        }
        if out.is_empty() {
            bail!("topic '{topic}' never speaks: it has a channel but no message");
        }
        out.sort_by_key(|m| m.0);
        Ok(out)
    }
}

/// What `import` did besides the trace.
pub struct ImportReport {
    /// Why each cut episode was cut short, one line each.
    pub cuts: Vec<String>,
    /// Fragments dropped because they hold no complete step.
    pub dropped: usize,
}

/// Reads `log_path` and maps it through `checked` into a trace of the logged system.
pub fn import(log_path: &Path, checked: &Checked) -> Result<(Trace, ImportReport)> {
    // The decoders meet users' bytes: a panic in one is an error, not a crash.
    crate::guard::decoding("MCAP log", || import_unguarded(log_path, checked))
}

fn import_unguarded(log_path: &Path, checked: &Checked) -> Result<(Trace, ImportReport)> {
    let log = read_log(log_path)?;
    let spec = &checked.spec;
    let system = logged::from_spec(checked.system_spec()?)?;
    let mut cache: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    let mut series = |name: &str, topic: &str, path: &fields::FieldPath| -> Result<Series> {
        if !cache.contains_key(topic) {
            cache.insert(topic.to_string(), log.decoded(topic, spec.time)?);
        }
        let mut s = Series {
            name: name.to_string(),
            ..Default::default()
        };
        for (t, v) in &cache[topic] {
            let x = path
                .number(v)
                .with_context(|| format!("topic '{topic}', message at {t} ns"))?;
            s.times.push(*t);
            s.values.push(x);
        }
        Ok(s)
    };
    let observations = spec
        .observation
        .iter()
        .zip(&checked.observation_paths)
        .map(|(o, p)| {
            series(&o.name, &o.topic, p).with_context(|| format!("observation '{}'", o.name))
        })
        .collect::<Result<Vec<_>>>()?;
    // A binary or categorical observable must hold its class codes (a boolean reads as 0/1):
    // the models' class heads train on them as labels.
    for (series, o) in observations
        .iter()
        .zip(&crate::system::System::spec(system).observables)
    {
        let Some(n) = o.kind.classes() else { continue };
        if let Some((t, v)) = series
            .times
            .iter()
            .zip(&series.values)
            .find(|(_, v)| !o.kind.holds_code(**v))
        {
            bail!(
                "observation '{}' is {} (codes 0..{}), but its message at {t} ns holds {v}",
                o.name,
                o.kind.label(),
                n - 1
            );
        }
    }
    let actions = spec
        .action
        .iter()
        .zip(&checked.action_paths)
        .map(|(a, p)| series(&a.name, &a.topic, p).with_context(|| format!("action '{}'", a.name)))
        .collect::<Result<Vec<_>>>()?;
    let reward_series = match &checked.reward {
        Reward::Field { topic, path } => Some(series("reward", topic, path).context("[reward]")?),
        Reward::Expression(_) => None,
    };
    let boundaries = match (spec.episodes.gap_s, &spec.episodes.topic) {
        (Some(gap), _) => Boundaries::Gap((gap * 1e9).round() as u64),
        (None, Some(topic)) => Boundaries::Resets(
            log.decoded(topic, spec.time)
                .context("[episodes] topic")?
                .into_iter()
                .map(|m| m.0)
                .collect(),
        ),
        (None, None) => unreachable!("checked by the spec"),
    };
    let dt_ns = (spec.dt * 1e9).round() as u64;
    let mut aligned = align::align(
        &observations,
        &actions,
        reward_series.as_ref(),
        &boundaries,
        dt_ns,
    );
    if aligned.episodes.is_empty() {
        bail!(
            "no complete step could be aligned on dt = {} s ({} fragment(s) dropped{})",
            spec.dt,
            aligned.dropped,
            aligned
                .cuts
                .first()
                .map(|c| format!("; first gap {c}"))
                .unwrap_or_default()
        );
    }
    let names: Vec<&str> = spec
        .observation
        .iter()
        .map(|o| o.name.as_str())
        .chain(spec.action.iter().map(|a| a.name.as_str()))
        .collect();
    // One meaning of `angle` from here on: wrapped into [−π, π), for the models, the metrics
    // and the reward expression alike; what the log held stays in the states.
    let longest = aligned
        .episodes
        .iter()
        .map(|e| e.actions.len())
        .max()
        .unwrap_or(0);
    let mut meta = RunMeta::new(system, "logged", None, longest);
    let logged: Vec<Vec<Vec<f64>>> = aligned
        .episodes
        .iter()
        .map(|e| e.observations.clone())
        .collect();
    super::wrap_observed_angles(
        crate::system::System::spec(system),
        aligned
            .episodes
            .iter_mut()
            .flat_map(|e| e.observations.iter_mut()),
        &mut meta,
    );
    let mut episodes = vec![];
    for ((i, e), states) in aligned.episodes.into_iter().enumerate().zip(logged) {
        let rewards = match (&checked.reward, e.rewards) {
            (_, Some(r)) => r,
            (Reward::Expression(expr), None) => {
                use exmex::prelude::*;
                let vars = expr.var_names();
                e.actions
                    .iter()
                    .zip(&e.observations)
                    .map(|(a, o)| {
                        let values: Vec<f64> = vars
                            .iter()
                            .map(|v| {
                                let j = names.iter().position(|n| n == v).expect("checked");
                                if j < o.len() {
                                    o[j]
                                } else {
                                    a[j - o.len()]
                                }
                            })
                            .collect();
                        expr.eval(&values)
                            .map_err(|err| anyhow::anyhow!("[reward] expr: {err}"))
                    })
                    .collect::<Result<Vec<f64>>>()?
            }
            (Reward::Field { .. }, None) => unreachable!("a reward series gives rewards"),
        };
        episodes.push(Episode {
            index: i as u32,
            epoch: 0,
            policy: "logged".into(),
            source: SOURCE_REAL.into(),
            states,
            observations: e.observations,
            actions: e.actions,
            rewards,
            terminated: false,
            reset_seed: None,
        });
    }
    meta.extra
        .insert("imported_from".into(), log_path.display().to_string());
    meta.extra.insert("log_spec".into(), checked.text.clone());
    Ok((
        Trace { meta, episodes },
        ImportReport {
            cuts: aligned.cuts,
            dropped: aligned.dropped,
        },
    ))
}

/// The `inspect-mcap` listing: per topic its schema, encodings, message count, rate and (for
/// decodable encodings) every field path of its first message with its type; with a log
/// spec, the range of every field it declares an `angle`, and whether it leaves [−π, π).
pub fn inspect(log_path: &Path, spec: Option<&Checked>) -> Result<String> {
    crate::guard::decoding("MCAP log", || inspect_unguarded(log_path, spec))
}

/// The lines of `inspect-mcap --spec` on the declared angles: a logged position that counts
/// turns is what a continuous joint or a multi-turn encoder reports, and `import-mcap` wraps it.
fn declared_angles(log: &Log, checked: &Checked) -> Result<String> {
    let mut out = String::new();
    for (o, path) in checked
        .spec
        .observation
        .iter()
        .zip(&checked.observation_paths)
    {
        if o.kind != "angle" {
            continue;
        }
        let values = log
            .decoded(&o.topic, checked.spec.time)?
            .iter()
            .map(|(t, v)| {
                path.number(v)
                    .with_context(|| format!("topic '{}', message at {t} ns", o.topic))
            })
            .collect::<Result<Vec<f64>>>()
            .with_context(|| format!("observation '{}'", o.name))?;
        let w = super::WrappedAngle::measure(&o.name, values.into_iter());
        let (lo, hi) = (w.min, w.max);
        let verdict = if w.outside == 0 {
            "inside [−π, π)".to_string()
        } else {
            format!(
                "LEAVES [−π, π) in {} of {} messages ({:.1} turns between its extremes): import-mcap wraps it and keeps the logged values in the state columns",
                w.outside,
                w.values,
                (hi - lo) / std::f64::consts::TAU
            )
        };
        writeln!(
            out,
            "  {} = {} {}  spans [{lo:.3}, {hi:.3}] rad: {verdict}",
            o.name, o.topic, o.field
        )?;
    }
    Ok(out)
}

fn inspect_unguarded(log_path: &Path, spec: Option<&Checked>) -> Result<String> {
    let log = read_log(log_path)?;
    let mut out = String::new();
    let times: Vec<u64> = log.messages.iter().map(|m| m.log_time).collect();
    let span = match (times.iter().min(), times.iter().max()) {
        (Some(a), Some(b)) => (b - a) as f64 / 1e9,
        _ => 0.0,
    };
    writeln!(
        out,
        "{}: {} topic(s), {} message(s) over {span:.3} s of log time",
        log_path.display(),
        log.topics().len(),
        log.messages.len()
    )?;
    for (id, c) in &log.channels {
        let mine: Vec<&Message> = log.messages.iter().filter(|m| m.channel == *id).collect();
        // The median interval: a log's silences between episodes would skew a mean rate.
        let mut times: Vec<u64> = mine.iter().map(|m| m.log_time).collect();
        times.sort_unstable();
        let mut gaps: Vec<u64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_unstable();
        let rate = match gaps.get(gaps.len() / 2) {
            Some(&g) if g > 0 => format!(
                "{:.2} Hz (median interval {:.1} ms)",
                1e9 / g as f64,
                g as f64 / 1e6
            ),
            _ => "–".into(),
        };
        writeln!(
            out,
            "\n{}  schema {} ({})  messages {}  count {}  rate {rate}",
            c.topic,
            if c.schema_name.is_empty() {
                "none"
            } else {
                &c.schema_name
            },
            if c.schema_encoding.is_empty() {
                "no schema"
            } else {
                &c.schema_encoding
            },
            c.message_encoding,
            mine.len()
        )?;
        match mine.first() {
            None => writeln!(out, "  (no message)")?,
            Some(m) => match decode::Decoder::for_channel(c).and_then(|d| d.decode(&m.data)) {
                Ok(v) => {
                    for (path, ty) in fields::leaf_paths(&v, 8) {
                        writeln!(out, "  {path}  {ty}")?;
                    }
                }
                Err(e) => writeln!(out, "  (fields not listed: {e})")?,
            },
        }
    }
    if let Some(checked) = spec {
        let angles = declared_angles(&log, checked)?;
        writeln!(
            out,
            "\nangles declared by the spec ({}):",
            if angles.is_empty() {
                "none"
            } else {
                "name = topic field"
            }
        )?;
        out.push_str(&angles);
    }
    Ok(out)
}
