//! A small YAML writer for the job files fdls emits: block mappings and
//! sequences, every string double-quoted (JSON string syntax is valid YAML),
//! so no value can change meaning by looking like a number, a bool or `~`.

use serde_json::Value;

/// A JSON value as block-style YAML.
pub fn to_yaml(v: &Value) -> String {
    let mut out = String::new();
    write_value(v, 0, &mut out, false);
    if !out.ends_with('\n') {
        out.push('\n');
    }
    out
}

fn scalar(v: &Value) -> String {
    match v {
        Value::String(s) => serde_json::to_string(s).unwrap_or_default(),
        Value::Null => "null".into(),
        other => other.to_string(),
    }
}

fn is_block(v: &Value) -> bool {
    matches!(v, Value::Object(m) if !m.is_empty()) || matches!(v, Value::Array(a) if !a.is_empty())
}

/// Writes `v` at `indent`; `inline_first` when the first line continues a `- `.
fn write_value(v: &Value, indent: usize, out: &mut String, inline_first: bool) {
    let pad = " ".repeat(indent);
    match v {
        Value::Object(m) if !m.is_empty() => {
            for (i, (k, val)) in m.iter().enumerate() {
                if !(inline_first && i == 0) {
                    out.push_str(&pad);
                }
                out.push_str(k);
                out.push(':');
                if is_block(val) {
                    out.push('\n');
                    let child = if matches!(val, Value::Array(_)) {
                        indent
                    } else {
                        indent + 2
                    };
                    write_value(val, child, out, false);
                } else {
                    out.push(' ');
                    out.push_str(&empty_or_scalar(val));
                    out.push('\n');
                }
            }
        }
        Value::Array(a) if !a.is_empty() => {
            for item in a {
                out.push_str(&pad);
                out.push_str("- ");
                if is_block(item) {
                    if matches!(item, Value::Array(_)) {
                        out.push('\n');
                        write_value(item, indent + 2, out, false);
                    } else {
                        write_value(item, indent + 2, out, true);
                    }
                } else {
                    out.push_str(&empty_or_scalar(item));
                    out.push('\n');
                }
            }
        }
        other => {
            out.push_str(&pad);
            out.push_str(&empty_or_scalar(other));
            out.push('\n');
        }
    }
}

fn empty_or_scalar(v: &Value) -> String {
    match v {
        Value::Object(_) => "{}".into(),
        Value::Array(_) => "[]".into(),
        other => scalar(other),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_blocks_and_quoted_strings() {
        let v = serde_json::json!({
            "a": "yes", "n": 3, "list": [{"name": "x", "deps": [{"on": "y"}]}, "z"], "empty": []
        });
        let y = to_yaml(&v);
        assert_eq!(
            y,
            "a: \"yes\"\nn: 3\nlist:\n- name: \"x\"\n  deps:\n  - on: \"y\"\n- \"z\"\nempty: []\n"
        );
    }
}
