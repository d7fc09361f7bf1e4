//! Parsing a config file's text with errors that name the file, the line and the field.

use super::ConfigError;
use serde::Deserialize;
use serde::de::DeserializeOwned;

/// Parse `text` as a `T`; `file` names the source in errors. A wrong-typed value is reported
/// with the dotted path of its field (tracked by `serde_path_to_error`, since RON's error
/// carries only a span) and what was found there.
pub(crate) fn parse_ron<T: DeserializeOwned>(text: &str, file: &str) -> Result<T, ConfigError> {
    let parse_error = |error: ron::error::SpannedError, field: Option<String>| {
        let mut column = error.span.start.col;
        let mut message = error.code.to_string();
        if let Some(field) = &field {
            message = format!("field `{field}`: {message}");
            if let (Some(kind), Some((rest, blanks))) =
                (expected_kind(&error.code), text_at(text, error.span.start))
                && let Some(found) = describe_value(rest)
            {
                // RON's span starts before the blanks in front of the value.
                column += blanks;
                message = format!("field `{field}`: expected {kind}, got {found}");
            }
        }
        ConfigError::Parse {
            file: file.to_string(),
            line: error.span.start.line,
            column,
            message,
        }
    };
    let mut deserializer =
        ron::de::Deserializer::from_str(text).map_err(|e| parse_error(e, None))?;
    let mut track = serde_path_to_error::Track::new();
    let value = T::deserialize(serde_path_to_error::Deserializer::new(
        &mut deserializer,
        &mut track,
    ));
    let value = match value {
        Ok(value) => value,
        Err(code) => {
            let error = deserializer.span_error(code);
            return Err(parse_error(error, field_path(&track.path())));
        }
    };
    deserializer
        .end()
        .map_err(|code| parse_error(deserializer.span_error(code), None))?;
    Ok(value)
}

/// The dotted path of the field being read (`wheel.pid.kp`, `list[2]`), or None at the top
/// level. A key serde could not name ends the path at its parent.
fn field_path(path: &serde_path_to_error::Path) -> Option<String> {
    use serde_path_to_error::Segment;
    let mut dotted = String::new();
    for segment in path {
        match segment {
            Segment::Seq { index } => dotted.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => {
                if !dotted.is_empty() {
                    dotted.push('.');
                }
                dotted.push_str(key);
            }
            Segment::Unknown => break,
        }
    }
    (!dotted.is_empty()).then_some(dotted)
}

/// The kind of value a RON type error expected, in words; None for other errors.
fn expected_kind(code: &ron::Error) -> Option<&'static str> {
    use ron::Error as E;
    Some(match code {
        E::ExpectedFloat => "a float",
        E::ExpectedInteger => "an integer",
        E::ExpectedBoolean => "a boolean",
        E::ExpectedString | E::ExpectedStringEnd => "a string",
        E::ExpectedStructLike | E::ExpectedNamedStructLike(_) => "a struct `( ... )`",
        E::ExpectedArray => "a list `[ ... ]`",
        E::ExpectedMap => "a map `{ ... }`",
        E::ExpectedChar => "a character",
        E::ExpectedUnit => "`()`",
        _ => return None,
    })
}

/// The rest of the line at `at` (RON's 1-based line and character column) from its first
/// non-blank character, and how many blank characters were skipped to get there.
fn text_at(text: &str, at: ron::error::Position) -> Option<(&str, usize)> {
    let line_start: usize = text
        .split_inclusive('\n')
        .take(at.line.checked_sub(1)?)
        .map(str::len)
        .sum();
    let line = text.get(line_start..)?.lines().next()?;
    let offset = line
        .char_indices()
        .nth(at.col.checked_sub(1)?)
        .map_or(line.len(), |(i, _)| i);
    let rest = line.get(offset..)?;
    let value = rest.trim_start();
    let blanks = rest.get(..rest.len() - value.len())?.chars().count();
    (!value.is_empty()).then_some((value, blanks))
}

/// The value `rest` starts with, in words: `a string "fast"`, `the integer 3`, `a list`, ...;
/// None when it is not one value.
fn describe_value(rest: &str) -> Option<String> {
    // Parse one value from here; what follows it (`, next: ...`) is not our business.
    let mut deserializer = ron::de::Deserializer::from_str(rest).ok()?;
    let value = ron::Value::deserialize(&mut deserializer).ok()?;
    Some(match value {
        ron::Value::String(s) => format!("a string {s:?}"),
        ron::Value::Char(c) => format!("a character {c:?}"),
        ron::Value::Bool(b) => format!("the boolean {b}"),
        ron::Value::Number(n) => {
            let written = rest
                .split([',', ')', ']', '\n'])
                .next()
                .unwrap_or("")
                .trim();
            match n {
                ron::value::Number::F32(_) | ron::value::Number::F64(_) => {
                    format!("the float {written}")
                }
                _ => format!("the integer {written}"),
            }
        }
        ron::Value::Map(_) => "a struct or map".into(),
        ron::Value::Seq(_) => "a list".into(),
        ron::Value::Unit => "`()`".into(),
        ron::Value::Option(_) => "an option".into(),
        ron::Value::Bytes(_) => "bytes".into(),
    })
}

/// 1-based line of the last component of a dotted field path, searching after its parents
/// (on the same line too: gains are often written `pid: (kp: 1.0, ki: 0.0, ...)`); 0 when not
/// found (the value came from a default).
pub(crate) fn field_line(text: &str, dotted: &str) -> usize {
    field_position(text, dotted).map_or(0, |(line, _)| line)
}

/// 1-based line and byte column just past the key of a dotted field path (see
/// [`field_line`]); None when not found.
pub(crate) fn field_position(text: &str, dotted: &str) -> Option<(usize, usize)> {
    let lines: Vec<&str> = text
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect();
    let (mut line, mut column) = (0, 0);
    for part in dotted.split('.') {
        // `crates[2]`: the key, then its list's third element.
        let (key, index) = match part.split_once('[') {
            Some((key, rest)) => (key, rest.strip_suffix(']')?.parse::<usize>().ok()),
            None => (part, None),
        };
        (line, column) = (line..lines.len()).find_map(|i| {
            let from = if i == line { column } else { 0 };
            lines
                .get(i)
                .and_then(|l| find_key(l, key, from))
                .map(|end| (i, end))
        })?;
        if let Some(index) = index {
            (line, column) = list_element(&lines, (line, column), index)?;
        }
    }
    Some((line + 1, column))
}

/// Line and byte column of the start of element `index` of the first list `[ ... ]` at or
/// after `from` (0-based line and byte column), skipping brackets inside strings.
fn list_element(lines: &[&str], from: (usize, usize), index: usize) -> Option<(usize, usize)> {
    let (mut depth, mut seen, mut in_string, mut expect_element) = (0usize, 0usize, false, false);
    for (i, line) in lines.iter().enumerate().skip(from.0) {
        let start = if i == from.0 { from.1 } else { 0 };
        for (at, c) in line.get(start..)?.char_indices() {
            if in_string {
                in_string = c != '"';
                continue;
            }
            if depth == 1 && expect_element && !c.is_whitespace() && c != ']' {
                if seen == index {
                    return Some((i, start + at));
                }
                seen += 1;
                expect_element = false;
            }
            match c {
                '"' => in_string = true,
                '[' | '(' | '{' => {
                    depth += 1;
                    expect_element |= depth == 1;
                }
                ']' | ')' | '}' => {
                    depth = depth.checked_sub(1)?;
                    if depth == 0 {
                        return None;
                    }
                }
                ',' if depth == 1 => expect_element = true,
                _ => {}
            }
        }
    }
    None
}

/// Byte offset just past the first whole-identifier `key` followed by `:` at or after `from`.
fn find_key(line: &str, key: &str, from: usize) -> Option<usize> {
    let is_ident = |c: char| c.is_alphanumeric() || c == '_';
    let mut start = from;
    while let Some(offset) = line.get(start..)?.find(key) {
        let at = start + offset;
        let end = at + key.len();
        let before_ok = !line.get(..at)?.chars().next_back().is_some_and(is_ident);
        if before_ok && line.get(end..)?.trim_start().starts_with(':') {
            return Some(end);
        }
        start = end;
    }
    None
}
