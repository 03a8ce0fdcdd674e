//! Documentation generated from the schema: a Markdown table and a JSON Schema fragment.

use crate::spec::{ParamSet, ParamSpec, ParamType};
use serde_json::{json, Map, Value};

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

fn range_text(spec: &ParamSpec) -> String {
    match spec.ty {
        ParamType::Enum(members) => members.join(", "),
        ParamType::Bool => String::new(),
        _ => match (spec.min, spec.max) {
            (None, None) => String::new(),
            (lo, hi) => format!(
                "[{}, {}]",
                lo.map_or("-inf".to_owned(), |x| x.to_string()),
                hi.map_or("+inf".to_owned(), |x| x.to_string())
            ),
        },
    }
}

/// The parameter docs table in Markdown: name, type, unit, range, default, writable, description.
///
/// "writable" reads `always` or `stopped only` (not while the cycle runs).
pub fn markdown_table<P: ParamSet>() -> String {
    let mut out = String::from(
        "| name | type | unit | range | default | writable | description |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for s in P::schema() {
        out.push_str(&format!(
            "| `{}` | {} | {} | {} | {} | {} | {} |\n",
            s.name,
            s.ty.name(),
            md_escape(s.unit),
            md_escape(&range_text(s)),
            md_escape(&s.default.to_string()),
            if s.writable_while_running {
                "always"
            } else {
                "stopped only"
            },
            md_escape(s.description)
        ));
    }
    out
}

/// The JSON Schema (OpenAPI 3.1 dialect) of one parameter's value.
pub fn param_value_schema(s: &ParamSpec) -> Value {
    let mut m = Map::new();
    match s.ty {
        ParamType::F64 => {
            m.insert("type".into(), json!("number"));
        }
        ParamType::I64 => {
            m.insert("type".into(), json!("integer"));
            m.insert("format".into(), json!("int64"));
        }
        ParamType::Bool => {
            m.insert("type".into(), json!("boolean"));
        }
        ParamType::Enum(members) => {
            m.insert("type".into(), json!("string"));
            m.insert("enum".into(), json!(members));
        }
    }
    if let Some(lo) = s.min {
        m.insert("minimum".into(), json!(lo));
    }
    if let Some(hi) = s.max {
        m.insert("maximum".into(), json!(hi));
    }
    m.insert("default".into(), s.default.to_json());
    m.insert("description".into(), json!(s.description));
    m.insert("x-unit".into(), json!(s.unit));
    m.insert(
        "x-writable-while-running".into(),
        json!(s.writable_while_running),
    );
    Value::Object(m)
}

/// A JSON Schema fragment (OpenAPI 3.1 dialect) describing the params object: one property per
/// parameter, no others. No property is required, so the same schema fits a partial PATCH batch.
pub fn openapi_schema<P: ParamSet>() -> Value {
    let props: Map<String, Value> = P::schema()
        .iter()
        .map(|s| (s.name.to_owned(), param_value_schema(s)))
        .collect();
    json!({
        "type": "object",
        "additionalProperties": false,
        "properties": props,
    })
}
