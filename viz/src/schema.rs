//! The JSON channels of a watch in the form the Foxglove app parses: a schema
//! and the messages that follow it, made together from a schemars schema and
//! a serde value.

use serde_json::{Map, Value};

/// The draft-07 JSON Schema of `T` in the app's form, every definition inlined.
///
/// The app (Foxglove and its open fork Lichtblick, `parseJsonSchema.ts`) takes a
/// schema whose root is an object and whose every field has one `type`; arrays
/// of scalars or of objects only; enumerations as numeric `oneOf` constants or
/// as strings. It drops a channel whose schema breaks one of these. The wire
/// types' own JSON keeps its shape (readers of `--format json` rely on it); here
/// a schemars schema and a serde value are put in the app's form together:
/// an `Option` is a field that may be absent (never `null`), a matrix a flat
/// array in row-major order, an enumeration of names a string.
pub fn app_schema<T: schemars::JsonSchema>() -> Value {
    let mut settings = schemars::generate::SchemaSettings::draft07();
    settings.inline_subschemas = true;
    let schema = settings.into_generator().into_root_schema_for::<T>();
    let mut schema = serde_json::to_value(schema).expect("a schema serialises");
    if let Value::Object(root) = &mut schema {
        object(root);
    }
    schema
}

/// `msg` as JSON in the app's form (see [`app_schema`]).
pub fn app_json<T: serde::Serialize>(msg: &T) -> Vec<u8> {
    let mut value = serde_json::to_value(msg).expect("a view's types serialise");
    app_value(&mut value);
    serde_json::to_vec(&value).expect("a JSON value serialises")
}

/// A value in the app's form: null members gone, arrays of arrays flattened.
fn app_value(v: &mut Value) {
    match v {
        Value::Object(members) => {
            members.retain(|_, m| !m.is_null());
            members.values_mut().for_each(app_value);
        }
        Value::Array(items) => {
            if !items.is_empty() && items.iter().all(Value::is_array) {
                let rows = std::mem::take(items);
                items.extend(rows.into_iter().flat_map(|row| match row {
                    Value::Array(row) => row,
                    _ => unreachable!("every item is an array"),
                }));
                // A matrix of matrices flattens all the way down.
                app_value(v);
                return;
            }
            items.iter_mut().for_each(app_value);
        }
        _ => {}
    }
}

/// An object schema: each of its fields in the app's form.
fn object(schema: &mut Map<String, Value>) {
    if let Some(Value::Object(properties)) = schema.get_mut("properties") {
        for field in properties.values_mut() {
            if let Value::Object(field) = field {
                one_field(field);
            }
        }
    }
}

/// One field's schema in the app's form.
fn one_field(field: &mut Map<String, Value>) {
    drop_null(field);
    string_enum(field);
    match field.get("type").and_then(Value::as_str) {
        Some("object") => object(field),
        Some("array") => array(field),
        _ => {}
    }
}

/// An optional field is absent, never null: `"type": [T, "null"]` becomes `T`,
/// and a `null` alternative of `anyOf`/`oneOf` goes (the other merged in).
fn drop_null(field: &mut Map<String, Value>) {
    if let Some(Value::Array(types)) = field.get_mut("type") {
        types.retain(|t| t != "null");
        if let [one] = types.as_slice() {
            let one = one.clone();
            field.insert("type".into(), one);
        }
    }
    for key in ["anyOf", "oneOf"] {
        let Some(Value::Array(alternatives)) = field.get_mut(key) else {
            continue;
        };
        alternatives.retain(|a| a.get("type").and_then(Value::as_str) != Some("null"));
        if let [Value::Object(only)] = alternatives.as_slice() {
            let only = only.clone();
            field.remove(key);
            for (k, v) in only {
                // The field's own words describe it better than its type's.
                field.entry(k).or_insert(v);
            }
        }
    }
}

/// `oneOf` string constants (a documented enum of names) become a string with
/// an `enum` of the names.
fn string_enum(field: &mut Map<String, Value>) {
    let Some(Value::Array(alternatives)) = field.get("oneOf") else {
        return;
    };
    let names: Option<Vec<Value>> = alternatives
        .iter()
        .map(|a| a.get("const").filter(|c| c.is_string()).cloned())
        .collect();
    if let Some(names) = names {
        field.remove("oneOf");
        field.insert("type".into(), "string".into());
        field.insert("enum".into(), Value::Array(names));
    }
}

/// An array of scalars or of objects; an array of arrays (a matrix) is flat.
fn array(field: &mut Map<String, Value>) {
    let mut dims = Vec::new();
    while let Some(Value::Object(items)) = field.get("items")
        && items.get("type").and_then(Value::as_str) == Some("array")
    {
        let inner = items.get("items").cloned();
        dims.push(items.get("maxItems").and_then(Value::as_u64));
        match inner {
            Some(inner) => field.insert("items".into(), inner),
            None => field.remove("items"),
        };
    }
    if !dims.is_empty() {
        let outer = field.get("maxItems").and_then(Value::as_u64);
        let shape: Option<Vec<u64>> = std::iter::once(outer).chain(dims).collect();
        let len = shape.as_ref().map(|s| s.iter().product::<u64>());
        let shape = shape.map_or("n x m".to_string(), |s| {
            s.iter().map(u64::to_string).collect::<Vec<_>>().join(" x ")
        });
        let what = field
            .get("description")
            .and_then(Value::as_str)
            .unwrap_or("A matrix")
            .trim_end_matches('.')
            .to_string();
        field.insert(
            "description".into(),
            format!("{what}, {shape}, flat in row-major order.").into(),
        );
        for bound in ["minItems", "maxItems"] {
            match len {
                Some(n) => field.insert(bound.into(), n.into()),
                None => field.remove(bound),
            };
        }
    }
    if let Some(Value::Object(items)) = field.get_mut("items") {
        one_field(items);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::msg::{Estimate, FollowerEstimate, View};
    use serde_json::json;

    #[test]
    fn a_matrix_is_flat_in_row_major_order_in_schema_and_value() {
        let schema = app_schema::<FollowerEstimate>();
        let p = &schema["properties"]["p"];
        assert_eq!(p["type"], "array");
        assert_eq!(p["items"]["type"], "number");
        assert_eq!(p["maxItems"], 9);
        assert!(p["description"].as_str().unwrap().contains("3 x 3"), "{p}");
        let mut v = json!({"p": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]});
        app_value(&mut v);
        assert_eq!(v["p"], json!([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]));
    }

    #[test]
    fn an_option_is_one_type_and_an_absent_field() {
        let schema = app_schema::<View>();
        let marker = &schema["properties"]["sightings"]["items"]["properties"]["marker"];
        assert_eq!(marker["type"], "number", "{marker}");
        let mut v = json!({"sightings": [{"target": 0, "centre": 0.5, "marker": null}]});
        app_value(&mut v);
        assert_eq!(v, json!({"sightings": [{"target": 0, "centre": 0.5}]}));
    }

    #[test]
    fn an_enum_of_names_is_a_string() {
        let schema = app_schema::<Estimate>();
        let mode = &schema["properties"]["followers"]["items"]["properties"]["mode"];
        assert_eq!(mode["type"], "string", "{mode}");
        assert_eq!(mode["enum"], json!(["Standard", "Active"]));
        assert!(mode.get("oneOf").is_none());
    }

    #[test]
    fn empty_lists_and_scalars_stay_as_they_are() {
        let mut v = json!({"a": [], "b": [1, 2], "c": {"d": 1.5, "e": null}});
        app_value(&mut v);
        assert_eq!(v, json!({"a": [], "b": [1, 2], "c": {"d": 1.5}}));
    }
}
