//! Message decoding by MCAP encoding (the three of MCAP's well-known registry that real logs
//! use), each into one JSON-like value that field paths read:
//! - `json` (schema `jsonschema` or none): serde_json;
//! - `protobuf` (schema: a FileDescriptorSet, as the Foxglove SDKs write): prost-reflect;
//! - `cdr` (schema `ros2msg`, ROS 2's .msg text with its dependencies): rerun's `re_ros_msg`
//!   walks the definition over a `re_cdr` reader.
//!
//! A channel's schema is parsed once ([`Decoder::for_channel`]), then every message with it.

use anyhow::{bail, Context, Result};
use prost_reflect::ReflectMessage;
use serde_json::{Map, Number, Value};

use super::Channel;

pub(crate) const SUPPORTED_ENCODINGS: [&str; 3] = ["json", "protobuf", "cdr"];

pub(crate) enum Decoder {
    Json,
    Protobuf(prost_reflect::MessageDescriptor),
    Cdr(Box<re_ros_msg::MessageSchema>),
}

impl Decoder {
    /// The decoder of a channel's messages, its schema parsed.
    pub(crate) fn for_channel(c: &Channel) -> Result<Self> {
        match c.message_encoding.as_str() {
            "json" => Ok(Decoder::Json),
            "protobuf" => {
                if c.schema_encoding != "protobuf" {
                    bail!(
                        "protobuf messages need a protobuf schema (a FileDescriptorSet), this one is '{}'",
                        c.schema_encoding
                    );
                }
                let pool = prost_reflect::DescriptorPool::decode(c.schema_data.as_slice())
                    .map_err(|e| {
                        anyhow::anyhow!("schema '{}' is no FileDescriptorSet ({e})", c.schema_name)
                    })?;
                let message = pool.get_message_by_name(&c.schema_name).with_context(|| {
                    format!(
                        "schema '{}' is not among the messages its FileDescriptorSet defines",
                        c.schema_name
                    )
                })?;
                Ok(Decoder::Protobuf(message))
            }
            "cdr" => {
                if c.schema_encoding != "ros2msg" {
                    bail!(
                        "cdr messages are decoded with a ros2msg schema, this one is '{}'",
                        c.schema_encoding
                    );
                }
                let text = std::str::from_utf8(&c.schema_data)
                    .context("the ros2msg schema is not UTF-8 text")?;
                let schema =
                    re_ros_msg::MessageSchema::parse(&c.schema_name, text).map_err(|e| {
                        anyhow::anyhow!("schema '{}' does not parse ({e:#})", c.schema_name)
                    })?;
                Ok(Decoder::Cdr(Box::new(schema)))
            }
            other => bail!(
                "message encoding '{other}' is not supported (supported: {})",
                SUPPORTED_ENCODINGS.join(", ")
            ),
        }
    }

    pub(crate) fn decode(&self, data: &[u8]) -> Result<Value> {
        match self {
            Decoder::Json => {
                serde_json::from_slice(data).map_err(|e| anyhow::anyhow!("not JSON ({e})"))
            }
            Decoder::Protobuf(desc) => {
                let m = prost_reflect::DynamicMessage::decode(desc.clone(), data).map_err(|e| {
                    anyhow::anyhow!("not a protobuf {} message ({e})", desc.full_name())
                })?;
                Ok(protobuf_value(&prost_reflect::Value::Message(m)))
            }
            Decoder::Cdr(schema) => cdr_message(schema, data),
        }
    }
}

fn number(x: f64) -> Value {
    Number::from_f64(x).map_or(Value::Null, Value::Number)
}

/// Every field of a protobuf message, unset ones at their defaults (so that paths and
/// `inspect-mcap` see the whole message).
fn protobuf_value(v: &prost_reflect::Value) -> Value {
    use prost_reflect::Value as P;
    match v {
        P::Bool(b) => Value::Bool(*b),
        P::I32(x) | P::EnumNumber(x) => Value::from(*x),
        P::I64(x) => Value::from(*x),
        P::U32(x) => Value::from(*x),
        P::U64(x) => Value::from(*x),
        P::F32(x) => number(f64::from(*x)),
        P::F64(x) => number(*x),
        P::String(s) => Value::String(s.clone()),
        P::Bytes(b) => Value::Array(b.iter().map(|x| Value::from(*x)).collect()),
        P::List(items) => Value::Array(items.iter().map(protobuf_value).collect()),
        P::Map(m) => Value::Object(
            m.iter()
                .map(|(k, v)| (format!("{k:?}"), protobuf_value(v)))
                .collect(),
        ),
        P::Message(m) => Value::Object(
            m.descriptor()
                .fields()
                .map(|f| (f.name().to_string(), protobuf_value(&m.get_field(&f))))
                .collect::<Map<_, _>>(),
        ),
    }
}

/// A CDR message (4-byte encapsulation header, then the body in its byte order) walked by
/// its ROS 2 definition.
fn cdr_message(schema: &re_ros_msg::MessageSchema, data: &[u8]) -> Result<Value> {
    use re_ros_msg::deserialize::{decode_message, MapResolver};
    let Some(header) = data.get(..4) else {
        bail!(
            "a CDR message needs its 4-byte encapsulation header, this one has {} bytes",
            data.len()
        );
    };
    // Dependencies are named `pkg/Type` or `pkg/msg/Type`: the resolver knows both.
    let mut names = vec![];
    for spec in schema
        .dependencies
        .iter()
        .chain(std::iter::once(&schema.spec))
    {
        names.push((spec.name.clone(), spec));
        if spec.name.contains("/msg/") {
            names.push((spec.name.replacen("/msg/", "/", 1), spec));
        }
    }
    let resolver = MapResolver::new(names);
    let body = &data[4..];
    let decoded = match header[1] {
        // CDR_BE / PL_CDR_BE and CDR_LE / PL_CDR_LE (and their CDR2 variants).
        0x00 | 0x02 | 0x06 | 0x10 => {
            let mut r = re_cdr::primitives::CdrReader::<re_cdr::BigEndian>::new(body);
            decode_message(&mut r, &schema.spec, &resolver)
        }
        0x01 | 0x03 | 0x07 | 0x11 => {
            let mut r = re_cdr::primitives::CdrReader::<re_cdr::LittleEndian>::new(body);
            decode_message(&mut r, &schema.spec, &resolver)
        }
        other => bail!(
            "unknown CDR representation identifier 0x{:02x}{other:02x}",
            header[0]
        ),
    }
    .map_err(|e| anyhow::anyhow!("not a CDR {} message ({e})", schema.spec.name))?;
    Ok(ros_value(&decoded))
}

fn ros_value(v: &re_ros_msg::deserialize::Value) -> Value {
    use re_ros_msg::deserialize::primitive_array::PrimitiveArray as A;
    use re_ros_msg::deserialize::Value as R;
    match v {
        R::Bool(b) => Value::Bool(*b),
        R::I8(x) => Value::from(*x),
        R::U8(x) => Value::from(*x),
        R::I16(x) => Value::from(*x),
        R::U16(x) => Value::from(*x),
        R::I32(x) => Value::from(*x),
        R::U32(x) => Value::from(*x),
        R::I64(x) => Value::from(*x),
        R::U64(x) => Value::from(*x),
        R::F32(x) => number(f64::from(*x)),
        R::F64(x) => number(*x),
        R::String(s) => Value::String(s.clone()),
        R::Array(items) | R::Sequence(items) => Value::Array(items.iter().map(ros_value).collect()),
        R::PrimitiveArray(a) | R::PrimitiveSeq(a) => Value::Array(match a {
            A::Bool(v) => v.iter().map(|x| Value::Bool(*x)).collect(),
            A::I8(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::U8(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::I16(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::U16(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::I32(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::U32(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::I64(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::U64(v) => v.iter().map(|x| Value::from(*x)).collect(),
            A::F32(v) => v.iter().map(|x| number(f64::from(*x))).collect(),
            A::F64(v) => v.iter().map(|x| number(*x)).collect(),
            A::String(v) => v.iter().map(|x| Value::String(x.clone())).collect(),
        }),
        R::Message(fields) => Value::Object(
            fields
                .iter()
                .map(|(k, v)| (k.clone(), ros_value(v)))
                .collect(),
        ),
    }
}
