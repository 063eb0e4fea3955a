//! Field paths into decoded messages: dotted names and `[i]` indexes (`position[0]`,
//! `pose.orientation.z`, `data[2]`), and the listing of every path a message has, with its
//! type, for `inspect-mcap`.

use anyhow::{bail, Result};
use serde_json::Value;

#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub struct FieldPath {
    text: String,
    steps: Vec<Step>,
}

impl FieldPath {
    pub fn parse(text: &str) -> Result<Self> {
        let mut steps = vec![];
        for part in text.split('.') {
            let (name, mut rest) = match part.find('[') {
                Some(i) => (&part[..i], &part[i..]),
                None => (part, ""),
            };
            if name.contains(']') || name.contains('[') {
                bail!("field '{text}': unbalanced brackets in '{part}'");
            }
            if name.is_empty() && steps.is_empty() && rest.is_empty() {
                bail!("field '{text}' is empty or has an empty name");
            }
            if !name.is_empty() {
                steps.push(Step::Key(name.to_string()));
            } else if rest.is_empty() {
                bail!("field '{text}' has an empty name between dots");
            }
            while !rest.is_empty() {
                let close = rest.find(']').filter(|_| rest.starts_with('['));
                let Some(close) = close else {
                    bail!("field '{text}': expected [INDEX] at '{rest}'");
                };
                let index: usize = rest[1..close].parse().map_err(|_| {
                    anyhow::anyhow!("field '{text}': '{}' is not an index", &rest[1..close])
                })?;
                steps.push(Step::Index(index));
                rest = &rest[close + 1..];
            }
        }
        Ok(FieldPath {
            text: text.to_string(),
            steps,
        })
    }

    pub fn text(&self) -> &str {
        &self.text
    }

    /// The number at this path of a decoded message: a number, or a boolean as 0/1.
    pub fn number(&self, message: &Value) -> Result<f64> {
        let mut at = message;
        for (i, step) in self.steps.iter().enumerate() {
            let next = match step {
                Step::Key(k) => at.get(k),
                Step::Index(j) => at.get(*j),
            };
            at = match next {
                Some(v) => v,
                None => {
                    let upto = prefix(&self.steps[..i]);
                    let what = match step {
                        Step::Key(k) => format!("no field '{k}'"),
                        Step::Index(j) => match at.as_array() {
                            Some(a) => format!("index {j} is out of range (length {})", a.len()),
                            None => format!("is not an array, cannot take [{j}]"),
                        },
                    };
                    let fields = at
                        .as_object()
                        .map(|o| {
                            format!(
                                " (fields: {})",
                                o.keys().cloned().collect::<Vec<_>>().join(", ")
                            )
                        })
                        .unwrap_or_default();
                    bail!(
                        "field '{}': {}{what}{fields}",
                        self.text,
                        if upto.is_empty() {
                            String::new()
                        } else {
                            format!("'{upto}' has ")
                        }
                    );
                }
            };
        }
        match at {
            Value::Number(n) => n
                .as_f64()
                .ok_or_else(|| anyhow::anyhow!("field '{}': not a finite number", self.text)),
            Value::Bool(b) => Ok(f64::from(u8::from(*b))),
            other => bail!(
                "field '{}' is {} ({}), not a number",
                self.text,
                type_name(other),
                truncate(&other.to_string())
            ),
        }
    }
}

fn prefix(steps: &[Step]) -> String {
    let mut s = String::new();
    for step in steps {
        match step {
            Step::Key(k) if s.is_empty() => s.push_str(k),
            Step::Key(k) => {
                s.push('.');
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

fn truncate(s: &str) -> String {
    if s.chars().count() > 40 {
        format!("{}…", s.chars().take(40).collect::<String>())
    } else {
        s.to_string()
    }
}

pub(crate) fn type_name(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "bool",
        Value::Number(n) if n.is_i64() || n.is_u64() => "integer",
        Value::Number(_) => "number",
        Value::String(_) => "string",
        Value::Array(_) => "array",
        Value::Object(_) => "object",
    }
}

/// Every leaf path of a decoded message with its type; arrays longer than `max_items` list
/// their first items and say how many there are.
pub(crate) fn leaf_paths(message: &Value, max_items: usize) -> Vec<(String, String)> {
    let mut out = vec![];
    walk(message, String::new(), max_items, &mut out);
    out
}

fn walk(v: &Value, path: String, max_items: usize, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(o) => {
            for (k, child) in o {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                walk(child, p, max_items, out);
            }
        }
        Value::Array(a) => {
            if a.is_empty() {
                out.push((format!("{path}[]"), "empty array".into()));
            }
            for (i, child) in a.iter().enumerate().take(max_items) {
                walk(child, format!("{path}[{i}]"), max_items, out);
            }
            if a.len() > max_items {
                out.push((
                    format!("{path}[{max_items}..{}]", a.len()),
                    format!("{} more", a.len() - max_items),
                ));
            }
        }
        leaf => out.push((path, type_name(leaf).into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn paths_reach_nested_fields_and_array_items() {
        let m = json!({"position": [0.5, -1.0], "header": {"stamp": {"sec": 3}}, "ok": true});
        let get = |p: &str| FieldPath::parse(p).unwrap().number(&m);
        assert_eq!(get("position[1]").unwrap(), -1.0);
        assert_eq!(get("header.stamp.sec").unwrap(), 3.0);
        assert_eq!(get("ok").unwrap(), 1.0);
        let e = get("position[2]").unwrap_err().to_string();
        assert!(e.contains("index 2 is out of range (length 2)"), "{e}");
        let e = get("velocity[0]").unwrap_err().to_string();
        assert!(
            e.contains("no field 'velocity'") && e.contains("fields: header, ok, position"),
            "{e}"
        );
        let e = get("header.stamp").unwrap_err().to_string();
        assert!(e.contains("is object"), "{e}");
        for bad in ["", "a..b", "a[x]", "a[1", "a]"] {
            assert!(FieldPath::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn leaf_paths_list_every_field_with_its_type() {
        let m = json!({"a": {"b": 1.5}, "v": [1, 2, 3]});
        let paths = leaf_paths(&m, 2);
        assert_eq!(
            paths,
            vec![
                ("a.b".to_string(), "number".to_string()),
                ("v[0]".into(), "integer".into()),
                ("v[1]".into(), "integer".into()),
                ("v[2..3]".into(), "1 more".into()),
            ]
        );
    }
}
