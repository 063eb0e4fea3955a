//! The log spec: a TOML file that maps a log's topics and fields to a system's observables,
//! actions, reward and episodes (docs/logs.md documents every key). Parsing checks everything
//! that can be checked without the log: kinds, bounds, field paths, the reward expression's
//! variables.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use super::fields::FieldPath;
use crate::system::logged::PREFIX;
use crate::system::{ActionSpace, Observable, ObservableKind, SystemSpec};

/// Which of a message's two MCAP timestamps the ticks are aligned on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TimeBase {
    /// When the recorder logged the message.
    #[default]
    Log,
    /// When its publisher sent it.
    Publish,
}

/// One `[[observation]]` table: an observable and where the log holds it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationField {
    /// The observable's name (unique among observations and actions; the reward expression
    /// reads it by this name).
    pub name: String,
    /// real | angle | binary | categorical
    pub kind: String,
    /// The number of classes of a categorical observable.
    #[serde(default)]
    pub classes: Option<u32>,
    /// The MCAP topic whose messages carry it.
    pub topic: String,
    /// Its path in those messages: dotted names and `[i]` indexes (`position[0]`).
    pub field: String,
}

/// One `[[action]]` table: a dimension of the box action and where the log holds it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionField {
    /// The action dimension's name (unique among observations and actions).
    pub name: String,
    /// The box's lower bound (finite, below `high`).
    pub low: f64,
    /// The box's upper bound (finite, above `low`).
    pub high: f64,
    /// The MCAP topic whose messages carry the commands.
    pub topic: String,
    /// Its path in those messages: dotted names and `[i]` indexes (`data[0]`).
    pub field: String,
}

/// The `[reward]` table: either `expr`, or `topic` and `field`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardField {
    /// An expression of the observables (at the step's start) and the step's actions.
    #[serde(default)]
    pub expr: Option<String>,
    /// The topic of logged reward messages (with `field`); the step's reward is the message
    /// nearest to its end, within dt/2.
    #[serde(default)]
    pub topic: Option<String>,
    /// The reward's path in the `topic` messages.
    #[serde(default)]
    pub field: Option<String>,
}

/// The `[episodes]` table: how the log is cut into episodes, by `gap_s` or by `topic`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRule {
    /// A silence of the observation topics longer than this starts a new episode.
    #[serde(default)]
    pub gap_s: Option<f64>,
    /// Every message on this topic starts a new episode.
    #[serde(default)]
    pub topic: Option<String>,
}

/// A log spec's TOML, as written (checked by [`Checked::parse`]).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogSpec {
    /// Names the system `log:NAME`: letters, digits, `_` or `-`.
    pub name: String,
    /// The model's step in seconds: messages are aligned to this grid.
    pub dt: f64,
    /// Which MCAP timestamp the messages are aligned on (default: the log time).
    #[serde(default)]
    pub time: TimeBase,
    /// The observables, in the observation's order (at least one).
    pub observation: Vec<ObservationField>,
    /// The action's dimensions, in order (at least one).
    pub action: Vec<ActionField>,
    /// How each step's reward is obtained.
    pub reward: RewardField,
    /// How the log is cut into episodes.
    pub episodes: EpisodeRule,
}

/// How a step's reward is obtained.
pub enum Reward {
    /// Computed from the step's observations (at its start) and actions by the parsed
    /// `expr`, whose variables are all observation or action names.
    Expression(Box<exmex::FlatEx<f64>>),
    /// Read from the log: the message on `topic` nearest to the step's end, within dt/2.
    Field {
        /// The topic of the reward messages.
        topic: String,
        /// The reward's path in those messages.
        path: FieldPath,
    },
}

/// A parsed and checked spec.
pub struct Checked {
    /// The spec as parsed.
    pub spec: LogSpec,
    /// The spec's text, embedded in the trace's metadata.
    pub text: String,
    /// Each observation's parsed `field`, in the spec's order.
    pub observation_paths: Vec<FieldPath>,
    /// Each action's parsed `field`, in the spec's order.
    pub action_paths: Vec<FieldPath>,
    /// How each step's reward is obtained, checked.
    pub reward: Reward,
}

impl Checked {
    /// Reads the spec file at `path` and checks it as [`Checked::parse`] does.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).context("cannot read the spec")?;
        Self::parse(&text)
    }

    /// Parses a spec's TOML text and checks everything that needs no log: the name, dt,
    /// kinds, bounds, field paths, the reward and the episode rule.
    pub fn parse(text: &str) -> Result<Self> {
        let spec: LogSpec = toml::from_str(text)
            .map_err(|e| anyhow::anyhow!("not a log spec: {}", e.to_string().replace('\n', " ")))?;
        if spec.name.is_empty()
            || !spec
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            bail!(
                "name '{}' must be letters, digits, '_' or '-' (it names the system log:NAME)",
                spec.name
            );
        }
        if !(spec.dt.is_finite() && spec.dt > 0.0) {
            bail!("dt must be a positive number of seconds, got {}", spec.dt);
        }
        if spec.observation.is_empty() || spec.action.is_empty() {
            bail!("a log spec needs at least one [[observation]] and one [[action]]");
        }
        let mut names: Vec<&str> = vec![];
        for n in spec
            .observation
            .iter()
            .map(|o| o.name.as_str())
            .chain(spec.action.iter().map(|a| a.name.as_str()))
        {
            if names.contains(&n) {
                bail!("the name '{n}' is used twice");
            }
            names.push(n);
        }
        let observation_paths = spec
            .observation
            .iter()
            .map(|o| {
                kind_of(o)?;
                FieldPath::parse(&o.field).with_context(|| format!("observation '{}'", o.name))
            })
            .collect::<Result<Vec<_>>>()?;
        let action_paths = spec
            .action
            .iter()
            .map(|a| {
                if !(a.low.is_finite() && a.high.is_finite() && a.low < a.high) {
                    bail!("action '{}': low must be below high, both finite", a.name);
                }
                FieldPath::parse(&a.field).with_context(|| format!("action '{}'", a.name))
            })
            .collect::<Result<Vec<_>>>()?;
        let reward = match (&spec.reward.expr, &spec.reward.topic, &spec.reward.field) {
            (Some(expr), None, None) => {
                use exmex::prelude::*;
                let parsed = exmex::parse::<f64>(expr)
                    .map_err(|e| anyhow::anyhow!("[reward] expr '{expr}' does not parse: {e}"))?;
                for v in parsed.var_names() {
                    if !names.contains(&v.as_str()) {
                        bail!(
                            "[reward] expr uses '{v}', which is no observation or action (known: {})",
                            names.join(", ")
                        );
                    }
                }
                Reward::Expression(Box::new(parsed))
            }
            (None, Some(topic), Some(field)) => Reward::Field {
                topic: topic.clone(),
                path: FieldPath::parse(field).context("[reward] field")?,
            },
            _ => bail!("[reward] needs either expr, or topic and field"),
        };
        match (spec.episodes.gap_s, &spec.episodes.topic) {
            (Some(g), None) if g.is_finite() && g > spec.dt => {}
            (Some(g), None) => bail!(
                "[episodes] gap_s must be a number of seconds above dt ({}), got {g}",
                spec.dt
            ),
            (None, Some(_)) => {}
            _ => bail!("[episodes] needs either gap_s or topic"),
        }
        Ok(Checked {
            spec,
            text: text.to_string(),
            observation_paths,
            action_paths,
            reward,
        })
    }

    /// The logged system's spec: observables of the given kinds, the observation as the
    /// (hidden) state, box actions.
    pub fn system_spec(&self) -> Result<SystemSpec> {
        let s = &self.spec;
        let observables = s
            .observation
            .iter()
            .map(|o| {
                Ok(Observable {
                    kind: kind_of(o)?,
                    ..Observable::real(&o.name)
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(SystemSpec {
            name: format!("{PREFIX}{}", s.name),
            dt: s.dt,
            observables,
            state: s.observation.iter().map(|o| o.name.clone()).collect(),
            action: ActionSpace::Box {
                names: s.action.iter().map(|a| a.name.clone()).collect(),
                low: s.action.iter().map(|a| a.low).collect(),
                high: s.action.iter().map(|a| a.high).collect(),
            },
            episode_limit: None,
            terminates: false,
            reference: None,
        })
    }
}

fn kind_of(o: &ObservationField) -> Result<ObservableKind> {
    Ok(match (o.kind.as_str(), o.classes) {
        ("real", None) => ObservableKind::Real,
        ("angle", None) => ObservableKind::Angle,
        ("binary", None) => ObservableKind::Binary,
        ("categorical", Some(n)) if n >= 2 => ObservableKind::Categorical(n),
        ("categorical", _) => bail!(
            "observation '{}': a categorical observable needs classes = N (N ≥ 2)",
            o.name
        ),
        (_, Some(_)) => bail!(
            "observation '{}': classes is only for kind = \"categorical\"",
            o.name
        ),
        (k, None) => bail!(
            "observation '{}': unknown kind '{k}' (known: real, angle, binary, categorical)",
            o.name
        ),
    })
}
