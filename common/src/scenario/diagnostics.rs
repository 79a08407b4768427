//! Messages about a scenario that name the file, the field and its line:column (DESIGN §4):
//! a [`Problem`] found in the values, rendered against the TOML text, and TOML errors made
//! readable.

use std::fmt::Write as _;
use std::ops::Range;

/// Where a scenario came from, for messages.
#[derive(Debug, Clone)]
pub enum Source {
    Embedded,
    File(String),
}

impl Source {
    pub(super) fn label(&self) -> String {
        match self {
            Source::Embedded => "the embedded paper scenario".into(),
            Source::File(p) => format!("`{p}`"),
        }
    }
}

/// One step of a path to a value in the TOML document.
#[derive(Debug, Clone, PartialEq)]
pub enum Seg {
    Key(&'static str),
    Index(usize),
}

/// A problem found in a scenario: where, what, and how to fix it.
#[derive(Debug, Clone)]
pub(super) struct Problem {
    pub(super) path: Vec<Seg>,
    /// Set when the value came from a command-line flag.
    pub(super) flag: Option<&'static str>,
    /// Other fields that share the blame (`dt` for "t_end is not a multiple of dt"): when one
    /// of them came from a flag and `path` did not, the message names that flag.
    pub(super) related: Vec<Vec<Seg>>,
    pub(super) what: String,
    pub(super) fix: Option<String>,
}

fn path_text(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => {
                let _ = write!(s, "[{i}]");
            }
        }
    }
    s
}

pub(super) fn problem(path: Vec<Seg>, what: impl Into<String>, fix: impl Into<String>) -> Problem {
    Problem {
        path,
        flag: None,
        related: Vec::new(),
        what: what.into(),
        fix: Some(fix.into()),
    }
}

/// A number for a message: rounded to 10 significant digits, so that 0.8999999999999999
/// reads as 0.9.
pub(super) fn nice(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let rounded: f64 = format!("{v:.9e}").parse().unwrap_or(v);
    rounded.to_string()
}

pub(super) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

pub(super) fn render_problem(text: &str, source: &Source, p: &Problem) -> String {
    let field = path_text(&p.path);
    let mut msg = match p.flag {
        Some(flag) => format!(
            "error: command-line flag `{flag}` (field `{field}`): {}",
            p.what
        ),
        None => {
            let loc = locate(text, &p.path)
                .map(|r| {
                    let (l, c) = line_col(text, r.start);
                    format!(", line {l}, column {c}")
                })
                .unwrap_or_default();
            format!(
                "error: scenario {}{loc}, field `{field}`: {}",
                source.label(),
                p.what
            )
        }
    };
    if let Some(fix) = &p.fix {
        let _ = write!(msg, "\n  fix: {fix}");
    }
    msg
}

/// Replaces Rust type names in serde's messages with words a scenario author uses.
fn plain_types(raw: &str) -> String {
    let mut m = raw.to_string();
    for (rust, plain) in [
        ("expected usize", "expected a whole number ≥ 0"),
        ("expected u64", "expected a whole number ≥ 0"),
        ("expected u32", "expected a whole number ≥ 0"),
        ("expected f64", "expected a number"),
        ("expected a sequence", "expected an array"),
        ("expected a map", "expected a table"),
    ] {
        m = m.replace(rust, plain);
    }
    if let Some(at) = m.find("expected struct ") {
        let rest = &m[at + "expected struct ".len()..];
        let end = rest
            .find(|c: char| !c.is_alphanumeric() && c != '_')
            .unwrap_or(rest.len());
        m = format!("{}expected a table{}", &m[..at], &rest[end..]);
    }
    m
}

/// For a "duplicate key" error (the document does not parse, so there is no tree to walk):
/// the dotted path of the key at `span`, found from the table header above it, and a message.
fn duplicate_key(text: &str, span: &Range<usize>) -> Option<(String, String)> {
    let key = text.get(span.clone())?.trim();
    if key.is_empty() {
        return None;
    }
    let line_start = text[..span.start].rfind('\n').map_or(0, |i| i + 1);
    let header_of = |line: &str| -> Option<(bool, String)> {
        let line = line.split('#').next().unwrap_or("").trim();
        if let Some(inner) = line.strip_prefix("[[") {
            Some((true, inner.split("]]").next()?.trim().to_string()))
        } else {
            let inner = line.strip_prefix('[')?;
            Some((false, inner.split(']').next()?.trim().to_string()))
        }
    };
    let this_line = text[line_start..].lines().next().unwrap_or("");
    if let Some((_, name)) = header_of(this_line) {
        return Some((
            name.clone(),
            format!("the table `[{name}]` is defined twice"),
        ));
    }
    if !text[line_start..span.start].trim().is_empty() {
        // Inside an inline table or a dotted key: name the key only.
        return Some((key.to_string(), format!("the key `{key}` is given twice")));
    }
    let lines: Vec<&str> = text[..line_start].lines().collect();
    let header = lines
        .iter()
        .enumerate()
        .rev()
        .find_map(|(n, l)| header_of(l).map(|h| (n, h)));
    let path = match header {
        None => key.to_string(),
        Some((_, (false, name))) => format!("{name}.{key}"),
        Some((n, (true, name))) => {
            let index = lines[..n]
                .iter()
                .filter(|l| header_of(l).is_some_and(|(aot, h)| aot && h == name))
                .count();
            format!("{name}[{index}].{key}")
        }
    };
    Some((path, format!("the key `{key}` is given twice")))
}

pub(super) fn render_toml_error(text: &str, source: &Source, e: &toml::de::Error) -> String {
    let span = e.span().filter(|r| !(r.is_empty() && r.start == 0));
    let loc = span
        .as_ref()
        .map(|r| {
            let (l, c) = line_col(text, r.start);
            format!(", line {l}, column {c}")
        })
        .unwrap_or_default();
    let raw = e.message().trim();
    let (field, message, fix) = explain_toml_error(text, span.as_ref(), raw);
    let mut msg = match field {
        Some(f) => format!(
            "error: scenario {}{loc}, field `{f}`: {message}",
            source.label()
        ),
        None => format!("error: scenario {}{loc}: {message}", source.label()),
    };
    if let Some(fix) = fix {
        let _ = write!(msg, "\n  fix: {fix}");
    }
    msg
}

/// A TOML error explained: the field (if one can be named), the message and the fix.
type Explained = (Option<String>, String, Option<String>);

fn explain_toml_error(text: &str, span: Option<&Range<usize>>, raw: &str) -> Explained {
    if let Some(rest) = raw.strip_prefix("missing field ") {
        return missing_field(text, span, rest.trim_matches('`'));
    }
    if raw == "duplicate key"
        && let Some((field, message)) = span.and_then(|r| duplicate_key(text, r))
    {
        return (
            Some(field),
            message,
            Some("keep one of them: TOML allows each key once per table".into()),
        );
    }
    let field = span
        .and_then(|r| path_at(text, r.start))
        .filter(|p| !p.is_empty());
    let fix = if raw.starts_with("unknown field") {
        Some("check the spelling; `lbcs-world scenario` prints every key with its meaning")
    } else if raw.starts_with("invalid type") || raw.starts_with("invalid value") {
        Some("see `lbcs-world scenario` for the expected type of this key")
    } else if raw.starts_with("invalid length") {
        Some("write the array with the number of elements given above")
    } else if raw.starts_with("unknown variant") {
        Some("use one of the values listed above")
    } else if field.is_none() {
        Some("fix the TOML syntax at that position")
    } else {
        None
    };
    (field, plain_types(raw), fix.map(String::from))
}

/// "missing field `name`": the span is the table that lacks it (nothing for the top level).
fn missing_field(text: &str, span: Option<&Range<usize>>, name: &str) -> Explained {
    let parent = span
        .and_then(|r| path_of_table(text, r))
        .unwrap_or_default();
    let full = if parent.is_empty() {
        name.to_string()
    } else {
        format!("{parent}.{name}")
    };
    if parent.is_empty() && name == "swarm" {
        return (
            Some(full),
            "there is no [[swarm]] table: a scenario needs at least one swarm".into(),
            Some(
                "add a [[swarm]] table with name, count, target and start; `lbcs-world scenario` prints a complete example"
                    .into(),
            ),
        );
    }
    let table = if parent.is_empty() {
        "the top level".to_string()
    } else {
        format!("`{parent}`")
    };
    (
        Some(full),
        format!("required field `{name}` is missing from {table}"),
        Some("add the field; `lbcs-world scenario` shows a complete example".into()),
    )
}

/// The span of the value at `path`, or of its deepest ancestor that the document has (the
/// `[[fault]]` header for a missing `fault[0].duration_ms`); `None` if not even the first
/// key is in the document.
fn locate(text: &str, path: &[Seg]) -> Option<Range<usize>> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut span = None;
    let mut table: Option<&DeTable> = Some(root.get_ref());
    let mut array: Option<&toml::de::DeArray> = None;
    for seg in path {
        let value = match (seg, table, array) {
            (Seg::Key(k), Some(t), _) => t.get(*k),
            (Seg::Index(i), _, Some(a)) => a.get(*i),
            _ => None,
        };
        let Some(value) = value else {
            return span;
        };
        span = Some(value.span());
        table = None;
        array = None;
        match value.get_ref() {
            DeValue::Table(t) => table = Some(t),
            DeValue::Array(a) => array = Some(a),
            _ => {}
        }
    }
    span
}

/// A visitor of [`walk_document`]: path, key span, value span.
type Visit<'a> = dyn FnMut(&str, Option<Range<usize>>, Range<usize>) + 'a;

/// Visits every key and array element of the document with its path, key span (none for an
/// array element) and value span. A `[table]`'s value span covers only its header, so the walk
/// goes into every table and array, whatever their spans.
fn walk_document(text: &str, visit: &mut Visit<'_>) -> Option<()> {
    use toml::de::{DeTable, DeValue};
    fn walk(v: &DeValue, path: &mut String, visit: &mut Visit<'_>) {
        let len = path.len();
        match v {
            DeValue::Table(t) => {
                for (k, val) in t.iter() {
                    if !path.is_empty() {
                        path.push('.');
                    }
                    path.push_str(k.get_ref());
                    visit(path, Some(k.span()), val.span());
                    walk(val.get_ref(), path, visit);
                    path.truncate(len);
                }
            }
            DeValue::Array(a) => {
                for (i, val) in a.iter().enumerate() {
                    let _ = write!(path, "[{i}]");
                    visit(path, None, val.span());
                    walk(val.get_ref(), path, visit);
                    path.truncate(len);
                }
            }
            _ => {}
        }
    }
    let root = DeTable::parse(text).ok()?;
    let mut path = String::new();
    walk(&DeValue::Table(root.into_inner()), &mut path, visit);
    Some(())
}

/// The path of the deepest key or value that contains `offset`.
fn path_at(text: &str, offset: usize) -> Option<String> {
    let mut best: Option<(usize, String)> = None;
    walk_document(text, &mut |path, key, value| {
        let hit = key.is_some_and(|k| k.contains(&offset)) || value.contains(&offset);
        let depth = path.matches(['.', '[']).count();
        if hit && best.as_ref().is_none_or(|(d, _)| depth >= *d) {
            best = Some((depth, path.to_string()));
        }
    })?;
    best.map(|(_, p)| p)
}

/// The path of the deepest table whose span is exactly `span`; "" (the top level) if none.
fn path_of_table(text: &str, span: &Range<usize>) -> Option<String> {
    let mut best: Option<(usize, String)> = None;
    walk_document(text, &mut |path, _, value| {
        let depth = path.matches(['.', '[']).count();
        if value == *span && best.as_ref().is_none_or(|(d, _)| depth >= *d) {
            best = Some((depth, path.to_string()));
        }
    })?;
    Some(best.map(|(_, p)| p).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_and_column_are_one_based() {
        assert_eq!(line_col("a\nbc\n", 3), (2, 2));
    }
}
