//! `topic echo`: each message's header fields, one line per message.

use anyhow::{Context, Result};
use serde_json::Value;

use super::header::{Field, Header};
use super::{EchoArgs, subscribe};

/// The fields `names` asks for, all of them if none.
fn select<T: Header>(names: &[String]) -> Result<Vec<&'static Field<T>>> {
    if names.is_empty() {
        return Ok(T::FIELDS.iter().collect());
    }
    names
        .iter()
        .map(|name| {
            T::FIELDS.iter().find(|(n, _)| n == name).with_context(|| {
                let known: Vec<&str> = T::FIELDS.iter().map(|(n, _)| *n).collect();
                format!(
                    "Unable to select --field {name} since {} messages have no such field (they have: {})",
                    T::TOPIC.name(),
                    known.join(", ")
                )
            })
        })
        .collect()
}

/// One message's fields as one line: `name=value` pairs (strings bare,
/// objects as JSON), or a JSON object.
fn format_fields<T: Header>(m: &T, fields: &[&Field<T>], as_json: bool) -> String {
    if as_json {
        let object: serde_json::Map<String, Value> = fields
            .iter()
            .map(|(name, read)| (name.to_string(), read(m)))
            .collect();
        return Value::Object(object).to_string();
    }
    let pairs: Vec<String> = fields
        .iter()
        .map(|(name, read)| match read(m) {
            Value::String(s) => format!("{name}={s}"),
            v => format!("{name}={v}"),
        })
        .collect();
    pairs.join(" ")
}

pub(super) fn echo<T: Header>(a: &EchoArgs) -> Result<()> {
    let fields = select::<T>(&a.fields)?;
    let mut n = 0;
    subscribe::<T>(
        &a.ipc,
        None,
        |m| {
            runtime::out_line!("{}", format_fields(m, &fields, a.json))?;
            n += 1;
            Ok(a.count == 0 || n < a.count)
        },
        |_| Ok(()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::OccupancyMsg;

    #[test]
    fn an_unknown_field_is_refused_naming_the_known_ones() {
        let err = select::<OccupancyMsg>(&["seq".into(), "bogus".into()]).unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with(
                "Unable to select --field bogus since occupancy messages have no such field"
            ),
            "{text}"
        );
        assert!(text.contains("weights_version"), "{text}");
        let picked = select::<OccupancyMsg>(&["weights_version".into(), "seq".into()]).unwrap();
        let names: Vec<&str> = picked.iter().map(|f| f.0).collect();
        assert_eq!(names, ["weights_version", "seq"]);
    }
}
