//! `treesph scene --explain`: a table of every scene field, rendered from the JSON Schema that
//! schemars derives from the scene types (their doc comments, serde names and defaults), so the
//! explanation cannot drift from what the parser accepts.

use serde_json::{Map, Value};
use std::fmt::Write as _;

/// One line of the table.
struct Row {
    path: String,
    kind: String,
    default: String,
    meaning: String,
}

/// Renders the schema of `Scene` as a table.
pub fn render(schema: &Value) -> String {
    let empty = Map::new();
    let defs = schema.get("$defs").and_then(Value::as_object).unwrap_or(&empty);
    let mut rows = Vec::new();
    walk(schema, defs, "", &mut rows);
    let width = rows.iter().map(|r| r.path.len()).max().unwrap_or(10).max(10) + 2;
    let kind_width = 30;
    let mut out = String::from(
        "treesph scene fields (JSON), generated from the scene types. Code units: G = 1 unless\n\
         gravity.gravitational_constant says otherwise. h is the kernel SUPPORT radius. Unknown\n\
         fields are errors. Fields of a tagged choice (type = ...) apply to that choice only.\n\n",
    );
    let _ = writeln!(out, "{:<width$}{:<kind_width$}{:<16}meaning", "field", "type", "default");
    for r in rows {
        // A long list of choices gets a line of its own, so the columns stay aligned.
        if r.kind.chars().count() >= kind_width {
            let _ = writeln!(out, "{:<width$}{}", r.path, r.kind);
            let _ = writeln!(out, "{:<width$}{:<kind_width$}{:<16}{}", "", "", r.default, r.meaning);
        } else {
            let _ = writeln!(out, "{:<width$}{:<kind_width$}{:<16}{}", r.path, r.kind, r.default, r.meaning);
        }
    }
    out
}

fn resolve<'a>(schema: &'a Value, defs: &'a Map<String, Value>) -> &'a Value {
    match schema.get("$ref").and_then(Value::as_str) {
        Some(r) => defs.get(r.trim_start_matches("#/$defs/")).map_or(schema, |d| resolve(d, defs)),
        None => schema,
    }
}

/// The description of a schema: its own, or the first line of its definition's.
fn description(schema: &Value, defs: &Map<String, Value>) -> String {
    let own = schema.get("description").or_else(|| resolve(schema, defs).get("description"));
    let text = own.and_then(Value::as_str).map(|d| d.split("\n\n").next().unwrap_or("").replace('\n', " "));
    // The first sentence; the type's documentation has the rest.
    text.map(|t| match t.find(". ") {
        Some(end) => t[..=end].to_string(),
        None => t,
    })
    .unwrap_or_default()
}

/// The branches of a choice (`oneOf` / `anyOf`), without the `null` of an `Option`.
fn branches(schema: &Value) -> Option<(Vec<&Value>, bool)> {
    let list = schema.get("oneOf").or_else(|| schema.get("anyOf"))?.as_array()?;
    let is_null = |v: &&Value| v.get("type").and_then(Value::as_str) == Some("null");
    let optional = list.iter().any(|v| is_null(&v));
    Some((list.iter().filter(|v| !is_null(v)).collect(), optional))
}

/// The string values a schema admits, if it is a choice of constants.
fn constants(schema: &Value, defs: &Map<String, Value>) -> Option<Vec<String>> {
    let s = resolve(schema, defs);
    if let Some(values) = s.get("enum").and_then(Value::as_array) {
        return Some(values.iter().filter_map(|v| v.as_str().map(String::from)).collect());
    }
    if let Some(c) = s.get("const").and_then(Value::as_str) {
        return Some(vec![c.to_string()]);
    }
    let (list, _) = branches(s)?;
    let mut all = Vec::new();
    for b in list {
        all.extend(constants(b, defs)?);
    }
    Some(all)
}

/// The tag field and value of a tagged-enum branch (`{"type": {"const": "ideal_gas"}, ...}`).
fn tag_of(branch: &Value) -> Option<(String, String)> {
    let props = branch.get("properties")?.as_object()?;
    props.iter().find_map(|(k, v)| {
        let c = v.get("const").and_then(Value::as_str)?;
        Some((k.clone(), c.to_string()))
    })
}

fn type_name(schema: &Value, defs: &Map<String, Value>) -> String {
    let s = resolve(schema, defs);
    if let Some(values) = constants(s, defs) {
        return values.join(" | ");
    }
    match s.get("type") {
        Some(Value::String(t)) => match t.as_str() {
            "array" => {
                let item = s.get("items").map_or("value".into(), |i| type_name(i, defs));
                if s.get("minItems").is_some() && s.get("minItems") == s.get("maxItems") {
                    format!("{item}[{}]", s["minItems"])
                } else {
                    format!("{item}[]")
                }
            }
            other => other.to_string(),
        },
        Some(Value::Array(list)) => {
            list.iter().filter_map(Value::as_str).filter(|t| *t != "null").collect::<Vec<_>>().join(" | ")
        }
        _ => match branches(s) {
            Some((list, _)) if list.len() == 1 => type_name(list[0], defs),
            _ => "value".into(),
        },
    }
}

fn default_of(schema: &Value, required: bool) -> String {
    match schema.get("default") {
        Some(Value::Null) => "absent".into(),
        Some(v) if v.is_object() => "(see below)".into(),
        Some(v) => v.to_string().trim_matches('"').to_string(),
        None if required => "(required)".into(),
        None => "absent".into(),
    }
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// Adds the rows of an object schema's properties under `prefix`.
fn walk(schema: &Value, defs: &Map<String, Value>, prefix: &str, rows: &mut Vec<Row>) {
    let s = resolve(schema, defs);
    let Some(props) = s.get("properties").and_then(Value::as_object) else { return };
    let required: Vec<&str> = s
        .get("required")
        .and_then(Value::as_array)
        .map(|r| r.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    for (key, sub) in props {
        let path = join(prefix, key);
        field(sub, defs, &path, required.contains(&key.as_str()), rows);
    }
}

fn field(sub: &Value, defs: &Map<String, Value>, path: &str, required: bool, rows: &mut Vec<Row>) {
    let meaning = description(sub, defs);
    let target = resolve(sub, defs);
    // Option<Block>: `anyOf [{$ref}, null]` — describe the block, marked optional.
    let (inner, optional) = match branches(target) {
        Some((list, true)) if list.len() == 1 => (resolve(list[0], defs), true),
        _ => (target, false),
    };
    let default = if optional && sub.get("default").is_none() { "absent".into() } else { default_of(sub, required) };
    if inner.get("properties").is_some() {
        rows.push(Row { path: path.into(), kind: "block".into(), default, meaning });
        walk(inner, defs, path, rows);
        return;
    }
    // A tagged choice: one row for the tag, then each branch's own fields.
    if let Some((list, _)) = branches(inner) {
        let tags: Vec<(String, String)> = list.iter().filter_map(|b| tag_of(resolve(b, defs))).collect();
        if !tags.is_empty() && tags.len() == list.len() {
            let tag = &tags[0].0;
            let values: Vec<&str> = tags.iter().map(|t| t.1.as_str()).collect();
            rows.push(Row { path: path.into(), kind: "block".into(), default, meaning });
            rows.push(Row {
                path: join(path, tag),
                kind: values.join(" | "),
                default: if required || !optional { "(required)".into() } else { "-".into() },
                meaning: "which one".into(),
            });
            for (b, (_, value)) in list.iter().zip(&tags) {
                let b = resolve(b, defs);
                let branch_meaning = description(b, defs);
                let mut sub_rows = Vec::new();
                walk(b, defs, path, &mut sub_rows);
                sub_rows.retain(|r| r.path != join(path, tag));
                rows.push(Row {
                    path: format!("  ({tag} = {value})"),
                    kind: String::new(),
                    default: String::new(),
                    meaning: branch_meaning,
                });
                rows.extend(sub_rows);
            }
            return;
        }
    }
    rows.push(Row { path: path.into(), kind: type_name(inner, defs), default, meaning });
}
