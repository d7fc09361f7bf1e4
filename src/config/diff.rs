//! Which fields differ between two values of a config type, from what to what.

use serde::Serialize;
use serde_json::Value;
use std::fmt;

/// One field that differs between two config values.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldChange {
    /// Dotted field path, e.g. `translation_pid.kp`.
    pub field: String,
    /// The previous value, as written in RON-like notation (`1.5`, `true`, `"x"`).
    pub from: String,
    /// The new value.
    pub to: String,
}

impl fmt::Display for FieldChange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} -> {}", self.field, self.from, self.to)
    }
}

/// The leaf fields that differ between `previous` and `next`, by dotted path (both are
/// serialized to a tree and walked together). Sorted by path; a value that cannot be
/// serialized yields no changes.
pub fn field_changes<T: Serialize>(previous: &T, next: &T) -> Vec<FieldChange> {
    let (Ok(a), Ok(b)) = (serde_json::to_value(previous), serde_json::to_value(next)) else {
        return Vec::new();
    };
    let mut changes = Vec::new();
    walk(&a, &b, &mut String::new(), &mut changes);
    changes
}

fn walk(a: &Value, b: &Value, path: &mut String, changes: &mut Vec<FieldChange>) {
    match (a, b) {
        (Value::Object(a), Value::Object(b)) => {
            for (key, a_value) in a {
                let b_value = b.get(key).unwrap_or(&Value::Null);
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(key);
                walk(a_value, b_value, path, changes);
                path.truncate(len);
            }
        }
        (Value::Array(a), Value::Array(b)) if a.len() == b.len() => {
            for (i, (a_value, b_value)) in a.iter().zip(b).enumerate() {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                walk(a_value, b_value, path, changes);
                path.truncate(len);
            }
        }
        _ if a != b => changes.push(FieldChange {
            field: path.clone(),
            from: a.to_string(),
            to: b.to_string(),
        }),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Inner {
        kp: f64,
        on: bool,
    }

    #[derive(Serialize)]
    struct Outer {
        pid: Inner,
        rate_hz: f64,
        polarity: i8,
        list: Vec<f64>,
    }

    fn outer(kp: f64, on: bool, rate_hz: f64, list: Vec<f64>) -> Outer {
        Outer {
            pid: Inner { kp, on },
            rate_hz,
            polarity: 1,
            list,
        }
    }

    #[test]
    fn equal_values_have_no_changes() {
        let a = outer(1.5, true, 50.0, vec![1.0]);
        assert!(field_changes(&a, &a).is_empty());
    }

    #[test]
    fn nested_and_top_level_changes_are_named_by_dotted_path() {
        let a = outer(1.5, true, 50.0, vec![1.0, 2.0]);
        let b = outer(2.0, false, 25.0, vec![1.0, 3.0]);
        let text: Vec<String> = field_changes(&a, &b)
            .iter()
            .map(ToString::to_string)
            .collect();
        assert_eq!(
            text,
            [
                "list[1] 2.0 -> 3.0",
                "pid.kp 1.5 -> 2.0",
                "pid.on true -> false",
                "rate_hz 50.0 -> 25.0"
            ]
        );
    }

    #[test]
    fn a_list_of_another_length_is_one_change() {
        let a = outer(1.5, true, 50.0, vec![1.0]);
        let b = outer(1.5, true, 50.0, vec![1.0, 2.0]);
        let changes = field_changes(&a, &b);
        assert_eq!(changes.len(), 1);
        assert_eq!(changes[0].to_string(), "list [1.0] -> [1.0,2.0]");
    }
}
