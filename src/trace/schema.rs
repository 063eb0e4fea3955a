//! The JSON Schemas of our MCAP messages, generated from a system's specification: a step
//! message per trace row, a future message per model-simulated future, and the episode
//! summary. `schemas/` keeps the generated copies of the built-in systems for readers who
//! want them without running mbrl; a test checks that they equal what this module makes.

use serde_json::{json, Map, Value};

use crate::system::{ActionSpace, SystemSpec};

pub(crate) const EPISODE_SCHEMA_NAME: &str = "mbrl.Episode";

pub(crate) fn step_schema_name(system: &str) -> String {
    format!("mbrl.{system}.Step")
}
pub(crate) fn future_schema_name(system: &str) -> String {
    format!("mbrl.{system}.Future")
}

/// An object schema with exactly the given properties, in order.
fn object_of(properties: Vec<(String, Value)>) -> Value {
    let required: Vec<&String> = properties.iter().map(|(n, _)| n).collect();
    let required = json!(required);
    let properties: Map<String, Value> = properties.into_iter().collect();
    json!({
        "type": "object",
        "additionalProperties": false,
        "required": required,
        "properties": properties,
    })
}

/// An object schema with exactly the named properties, each of the schema `item`.
fn named_object(names: &[&str], item: &Value) -> Value {
    object_of(
        names
            .iter()
            .map(|n| (n.to_string(), item.clone()))
            .collect(),
    )
}

fn nullable(mut schema: Value, description: &str) -> Value {
    json!({ "anyOf": [schema.take(), { "type": "null" }], "description": description })
}

/// The schema of one action: an index into the discrete values, or the named box inputs.
fn action_schema(space: &ActionSpace) -> Value {
    match space {
        ActionSpace::Discrete { values, .. } => json!({
            "type": "integer",
            "minimum": 0,
            "maximum": values.len() - 1,
        }),
        ActionSpace::Box { names, low, high } => object_of(
            names
                .iter()
                .enumerate()
                .map(|(j, n)| {
                    (
                        n.clone(),
                        json!({ "type": "number", "minimum": low[j], "maximum": high[j] }),
                    )
                })
                .collect(),
        ),
    }
}

fn source_schema(pattern: &str) -> Value {
    json!({ "type": "string", "pattern": pattern })
}

/// The step message of a system's traces (one per row).
pub(crate) fn step_schema(spec: &SystemSpec) -> Value {
    let number = json!({ "type": "number" });
    let mut properties = Map::new();
    let mut required: Vec<String> = vec![];
    let mut add = |name: &str, schema: Value| {
        properties.insert(name.to_string(), schema);
        required.push(name.to_string());
    };
    add(
        "episode",
        json!({ "type": "integer", "minimum": 0, "description": "episode index within the run" }),
    );
    add(
        "epoch",
        json!({ "type": "integer", "description": "MBRL epoch (reference files: epoch_id)" }),
    );
    add(
        "step",
        json!({ "type": "integer", "minimum": 0, "description": "row index within the episode" }),
    );
    add(
        "time_ns",
        json!({ "type": "integer", "minimum": 0, "description": format!("log time: row index within the run x {} s", spec.dt) }),
    );
    add(
        "restart",
        json!({ "type": "boolean", "description": "true on an episode's first row" }),
    );
    add(
        "observation",
        named_object(&spec.observation_names(), &number),
    );
    add("state", named_object(&spec.state_names(), &number));
    add(
        "action",
        nullable(
            action_schema(&spec.action),
            "the action taken at this row; null on the final row",
        ),
    );
    add(
        "applied",
        nullable(
            named_object(&spec.action.names(), &number),
            "the physical inputs the action applies (a discrete index looked up); null on the final row",
        ),
    );
    add(
        "reward",
        nullable(
            json!({ "type": "number" }),
            "reward of the step this row's action takes; null on the final row",
        ),
    );
    for (flag, what) in [
        (
            "terminated",
            "the system ended the episode at this row's step",
        ),
        (
            "truncated",
            "the episode was cut at its length at this row's step",
        ),
    ] {
        add(
            flag,
            nullable(
                json!({ "type": "boolean" }),
                &format!("{what}; null on the final row"),
            ),
        );
    }
    add("policy", json!({ "type": "string", "minLength": 1 }));
    add("source", source_schema("^(real|model:.+)$"));
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": step_schema_name(&spec.name),
        "description": format!("One row of a {} trace: the observation reached at this step, the action then taken and the reward of that step. The last row of an episode has no action and no reward.", spec.name),
        "type": "object",
        "additionalProperties": false,
        "required": required,
        "properties": properties,
    })
}

/// The future message of a system (one model-simulated future).
pub(crate) fn future_schema(spec: &SystemSpec) -> Value {
    let series = json!({ "type": "array", "items": { "type": "number" }, "minItems": 2 });
    let action_item = match &spec.action {
        ActionSpace::Discrete { .. } => action_schema(&spec.action),
        ActionSpace::Box { names, .. } => json!({
            "type": "array",
            "items": { "type": "number" },
            "minItems": names.len(),
            "maxItems": names.len(),
            "description": format!("values of {}", names.join(", ")),
        }),
    };
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": future_schema_name(&spec.name),
        "description": format!("One model-simulated future of a {} trace: from the recorded observation at (start_episode, start_step), the model's sampled observations over `horizon` steps while following the recorded actions. observations[name][h] is horizon step h (0 = the recorded start).", spec.name),
        "type": "object",
        "additionalProperties": false,
        "required": ["source", "model", "fold", "split", "start_episode", "start_step", "future_index", "horizon", "time_ns", "observations", "actions"],
        "properties": {
            "source": source_schema("^model:.+$"),
            "model": { "type": "string", "minLength": 1 },
            "fold": { "type": "integer", "minimum": 0, "description": "cross-validation fold (split plan: the loop epoch)" },
            "split": { "enum": ["train", "valid", "test", "plan"] },
            "start_episode": { "type": "integer", "minimum": 0 },
            "start_step": { "type": "integer", "minimum": 0 },
            "future_index": { "type": "integer", "minimum": 0 },
            "horizon": { "type": "integer", "minimum": 1 },
            "time_ns": { "type": "integer", "minimum": 0, "description": "log time of the start row in its trace" },
            "observations": named_object(&spec.observation_names(), &series),
            "actions": { "type": "array", "items": action_item, "minItems": 1 },
        },
    })
}

/// The episode summary message (the same for every system).
pub(crate) fn episode_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": EPISODE_SCHEMA_NAME,
        "description": "Summary of one finished episode, written after its last step message.",
        "type": "object",
        "additionalProperties": false,
        "required": ["episode", "epoch", "steps", "policy", "source", "total_reward", "mean_reward", "first_time_ns", "last_time_ns", "terminated"],
        "properties": {
            "episode": { "type": "integer", "minimum": 0 },
            "epoch": { "type": "integer" },
            "steps": { "type": "integer", "minimum": 1, "description": "number of actions (the episode has steps + 1 rows)" },
            "policy": { "type": "string", "minLength": 1 },
            "source": source_schema("^(real|model:.+)$"),
            "total_reward": { "type": "number" },
            "mean_reward": { "type": "number" },
            "first_time_ns": { "type": "integer", "minimum": 0 },
            "last_time_ns": { "type": "integer", "minimum": 0 },
            "terminated": { "type": "boolean", "description": "the system ended the episode (otherwise it was cut at its length)" },
            "reset_seed": { "type": ["integer", "null"], "minimum": 0, "description": "seed the environment was reset with (env.reset(seed=...)); null for imported data" },
        },
    })
}

/// A schema as the text stored in MCAP files and in `schemas/`.
pub(crate) fn text(schema: &Value) -> String {
    let mut s = serde_json::to_string_pretty(schema).expect("a schema serialises");
    s.push('\n');
    s
}

/// (file name, text) of every schema file of the given systems, as `schemas/` holds them.
pub(crate) fn files(specs: &[&SystemSpec]) -> Vec<(String, String)> {
    let mut out = vec![("episode.schema.json".to_string(), text(&episode_schema()))];
    for spec in specs {
        out.push((
            format!("{}.step.schema.json", spec.name),
            text(&step_schema(spec)),
        ));
        out.push((
            format!("{}.future.schema.json", spec.name),
            text(&future_schema(spec)),
        ));
    }
    out
}
