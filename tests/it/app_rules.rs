//! The Foxglove app's rules for a channel, written from what the app does
//! (Lichtblick's `packages/mcap-support/src/parseChannel.ts` and
//! `parseJsonSchema.ts`; Foxglove's are the same), not from the code that makes
//! our schemas: the app drops a channel that breaks one and plots nothing of it.
//! Then the channels of a live view and of a recording are held to them.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use prost::Message as _;
use serde_json::Value;

/// Why the app would refuse a channel: its topic and what the app says.
#[derive(Debug)]
pub struct Refused {
    pub topic: String,
    pub why: String,
}

/// One refused channel a line, `topic: why`.
pub fn listed(refused: &[Refused]) -> String {
    refused
        .iter()
        .map(|r| format!("\n  {}: {}", r.topic, r.why))
        .collect()
}

/// Whether the app opens a channel of `message_encoding` with this schema.
pub fn check_channel(
    topic: &str,
    message_encoding: &str,
    schema_name: &str,
    schema_encoding: &str,
    schema: &[u8],
) -> Result<(), Refused> {
    let refuse = |why: String| Refused {
        topic: topic.to_string(),
        why,
    };
    match message_encoding {
        "json" => {
            if !schema_encoding.is_empty() && schema_encoding != "jsonschema" {
                return Err(refuse(format!(
                    "json with schema encoding '{schema_encoding}' (expected jsonschema)"
                )));
            }
            if schema.is_empty() {
                return Ok(());
            }
            let root: Value = serde_json::from_slice(schema)
                .map_err(|e| refuse(format!("the schema is no JSON: {e}")))?;
            if !root.is_object() {
                return Err(refuse("Invalid schema, expected JSON object".into()));
            }
            json_schema(&root, schema_name, &[]).map_err(refuse)
        }
        "protobuf" => {
            if schema_encoding != "protobuf" {
                return Err(refuse(format!(
                    "protobuf with schema encoding '{schema_encoding}' (expected protobuf)"
                )));
            }
            let set = prost_types::FileDescriptorSet::decode(schema)
                .map_err(|e| refuse(format!("no FileDescriptorSet: {e}")))?;
            // protobufjs looks the schema's name up among the set's messages.
            let names: BTreeSet<String> = set
                .file
                .iter()
                .flat_map(|f| {
                    f.message_type
                        .iter()
                        .map(move |m| format!("{}.{}", f.package(), m.name()))
                })
                .collect();
            if names.contains(schema_name) {
                Ok(())
            } else {
                Err(refuse(format!("no message {schema_name} in {names:?}")))
            }
        }
        other => Err(refuse(format!("Unsupported encoding {other}"))),
    }
}

/// `parseJsonSchema`'s walk: an object whose every property is a numeric
/// `oneOf`, or one of the types it knows, arrays holding scalars or objects.
fn json_schema(schema: &Value, type_name: &str, path: &[&str]) -> Result<(), String> {
    if schema["type"] != "object" {
        return Err(format!(
            "Expected \"type\": \"object\" for schema {type_name}, got {}",
            schema["type"]
        ));
    }
    let Some(properties) = schema.get("properties").and_then(Value::as_object) else {
        return Ok(());
    };
    for (name, field) in properties {
        let here: Vec<&str> = path.iter().copied().chain([name.as_str()]).collect();
        if let Some(alternatives) = field.get("oneOf").and_then(Value::as_array) {
            if alternatives.iter().all(|a| a["const"].is_number()) {
                continue;
            }
            return Err(format!(
                "Unsupported type for {}: oneOf alternatives must have number values",
                here.join(".")
            ));
        }
        match field["type"].as_str() {
            Some("boolean" | "number" | "integer") => {}
            Some("string") => match field.get("contentEncoding") {
                None => {}
                Some(e) if e == "base64" => {}
                Some(e) => {
                    return Err(format!(
                        "Unsupported contentEncoding {e} in {}",
                        here.join(".")
                    ));
                }
            },
            Some("object") => json_schema(field, &format!("{type_name}.{name}"), &here)?,
            Some("array") => {
                let items = &field["items"];
                match items["type"].as_str() {
                    Some("boolean" | "number" | "integer") => {}
                    Some("string") if items.get("contentEncoding").is_none() => {}
                    Some("object") => json_schema(items, &format!("{type_name}.{name}"), &here)?,
                    _ => {
                        return Err(format!(
                            "Unsupported type {} for array item {}",
                            items["type"],
                            here.join(".")
                        ));
                    }
                }
            }
            _ => {
                return Err(format!(
                    "Unsupported type {} for {}",
                    field["type"],
                    here.join(".")
                ));
            }
        }
    }
    Ok(())
}

/// Whether a JSON message is what its schema says, field by field: a field
/// is absent or of its one type (a `null` is neither).
pub fn check_message(schema: &Value, msg: &Value, path: &str) -> Result<(), String> {
    let fits = |ty: &str, v: &Value| match ty {
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64(),
        "boolean" => v.is_boolean(),
        "string" => v.is_string(),
        "object" => v.is_object(),
        "array" => v.is_array(),
        _ => false,
    };
    let Some(properties) = schema.get("properties").and_then(Value::as_object) else {
        return Ok(());
    };
    let Some(members) = msg.as_object() else {
        return Err(format!("{path} is {msg}, not an object"));
    };
    for (name, v) in members {
        let here = format!("{path}.{name}");
        let Some(field) = properties.get(name) else {
            return Err(format!("{here} is not in the schema"));
        };
        let ty = field["type"].as_str().unwrap_or("oneOf");
        if field.get("oneOf").is_some() {
            continue;
        }
        if !fits(ty, v) {
            return Err(format!("{here} is {v}, the schema says {ty}"));
        }
        match ty {
            "object" => check_message(field, v, &here)?,
            "array" => {
                let item_ty = field["items"]["type"].as_str().unwrap_or_default();
                for (i, item) in v.as_array().into_iter().flatten().enumerate() {
                    let here = format!("{here}[{i}]");
                    if !fits(item_ty, item) {
                        return Err(format!("{here} is {item}, the schema says {item_ty}"));
                    }
                    if item_ty == "object" {
                        check_message(&field["items"], item, &here)?;
                    }
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Every channel of an MCAP file the app would refuse, with every JSON
/// channel's first message that is not what its schema says; and how many
/// channels the file has.
pub fn refused_in_recording(path: &Path) -> (usize, Vec<Refused>) {
    let bytes = std::fs::read(path).unwrap();
    // Each channel's JSON Schema while its messages are still to be checked.
    let mut channels: BTreeMap<u16, Option<Value>> = BTreeMap::new();
    let mut refused = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.expect("a whole recording");
        let c = &m.channel;
        let schema = channels.entry(c.id).or_insert_with(|| {
            let (name, encoding, data) = c.schema.as_ref().map_or(("", "", &[][..]), |s| {
                (s.name.as_str(), s.encoding.as_str(), s.data.as_ref())
            });
            match check_channel(&c.topic, &c.message_encoding, name, encoding, data) {
                Ok(()) if c.message_encoding == "json" => serde_json::from_slice(data).ok(),
                Ok(()) => None,
                Err(r) => {
                    refused.push(r);
                    None
                }
            }
        });
        if let Some(s) = schema {
            let msg: Value = serde_json::from_slice(&m.data).unwrap();
            if let Err(why) = check_message(s, &msg, "") {
                refused.push(Refused {
                    topic: c.topic.clone(),
                    why,
                });
                *schema = None;
            }
        }
    }
    (channels.len(), refused)
}

/// The schemas of the view's types as the view made them before it put them
/// in the app's form (plain schemars, draft 07, inlined): the rules refuse them.
#[test]
fn the_rules_refuse_what_the_app_refused() {
    fn raw<T: schemars::JsonSchema>() -> Vec<u8> {
        let mut settings = schemars::generate::SchemaSettings::draft07();
        settings.inline_subschemas = true;
        let schema = settings.into_generator().into_root_schema_for::<T>();
        serde_json::to_vec(&schema).unwrap()
    }
    use formation_wire::msg::{Estimate, View};
    let why = |name: &str, schema: Vec<u8>| {
        check_channel("/t", "json", name, "jsonschema", &schema)
            .unwrap_err()
            .why
    };
    let plot = why("FollowerPlot", raw::<formation_viz::scene::FollowerPlot>());
    assert!(plot.contains("for rho"), "{plot}");
    let view = why("View", raw::<View>());
    assert!(view.contains("sightings.marker"), "{view}");
    let estimate = why("Estimate", raw::<Estimate>());
    assert!(estimate.contains("followers"), "{estimate}");
    // A nested array, a string oneOf, a bare encoding: each is refused.
    let nested = br#"{"type":"object","properties":{"p":{"type":"array","items":{"type":"array","items":{"type":"number"}}}}}"#;
    assert!(why("M", nested.to_vec()).contains("for array item p"));
    let names = br#"{"type":"object","properties":{"m":{"oneOf":[{"const":"a"},{"const":"b"}]}}}"#;
    assert!(why("M", names.to_vec()).contains("number values"));
    assert!(check_channel("/raw", "zenoh", "", "", &[]).is_err());
    // And what the app takes passes.
    let good = br#"{"type":"object","properties":{"a":{"type":"array","items":{"type":"object","properties":{"x":{"type":"number"}}}},"m":{"oneOf":[{"const":0,"title":"A"}]}}}"#;
    assert!(check_channel("/t", "json", "M", "jsonschema", good).is_ok());
    let schema: Value = serde_json::from_slice(good).unwrap();
    assert!(check_message(&schema, &serde_json::json!({"a": [{"x": 1.0}]}), "").is_ok());
    assert!(check_message(&schema, &serde_json::json!({"a": [{"x": null}]}), "").is_err());
}
