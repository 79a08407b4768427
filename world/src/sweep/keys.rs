//! The keys of `--set KEY=V1,V2,…`: a dotted path to one or more values of a scenario, found
//! in the scenario's own TOML document (as a `toml::Value`), so that every value a scenario
//! has is addressable without a list of keys to keep up to date with the schema:
//!
//! - a table's key by name: `seed`, `time.dt`, `monitor.verify_every`;
//! - an array's element by index: `obstacle.0.radius`, `swarm.1.count`, `target.center.0`;
//! - an element of an array of tables by its `name`: `swarm.red.gains.alpha`;
//! - every element: `swarm.*.gains.alpha`.
//!
//! A key is looked up in the scenario as written and, for what the file leaves to its
//! defaults, in the same scenario with every default filled in (`defaults`), so
//! `supervision.max_restarts` addresses a value even in a file that does not spell it out.

use toml::{Table, Value};

/// One step from a TOML value to one inside it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Step {
    Key(String),
    Index(usize),
}

/// A concrete value's place in a scenario document.
pub type Place = Vec<Step>;

/// `swarm[0].gains.alpha`: a place as the scenario's own messages name fields.
pub fn place_text(place: &[Step]) -> String {
    let mut s = String::new();
    for step in place {
        match step {
            Step::Key(k) if s.is_empty() => s.push_str(k),
            Step::Key(k) => {
                s.push('.');
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// The type of the value a key addresses, which every value given for it must have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Integer,
    Float,
    Boolean,
    String,
}

impl Kind {
    fn of(v: &Value) -> Option<Kind> {
        match v {
            Value::Integer(_) => Some(Kind::Integer),
            Value::Float(_) => Some(Kind::Float),
            Value::Boolean(_) => Some(Kind::Boolean),
            Value::String(_) => Some(Kind::String),
            Value::Datetime(_) | Value::Array(_) | Value::Table(_) => None,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Kind::Integer => "an integer",
            Kind::Float => "a number",
            Kind::Boolean => "true or false",
            Kind::String => "a string",
        }
    }
}

/// What a key addresses: one place or more (`*`), all of one kind.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub places: Vec<Place>,
    pub kind: Kind,
}

/// Why a key or a value is refused: what is wrong and how to fix it.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyError {
    pub what: String,
    pub fix: String,
}

fn refuse(what: String, fix: String) -> KeyError {
    KeyError { what, fix }
}

/// The places `key` addresses in `base` (the scenario as written), looking in `defaults`
/// (the same scenario with its defaults filled in) for what `base` leaves out.
pub fn resolve(key: &str, base: &Table, defaults: &Table) -> Result<Target, KeyError> {
    let segs: Vec<&str> = key.split('.').collect();
    if segs.iter().any(|s| s.is_empty()) {
        return Err(refuse(
            format!("`{key}` is not a key path"),
            "write the path with dots between its parts, e.g. `time.dt` or `swarm.red.gains.alpha`"
                .into(),
        ));
    }
    let mut walk = Walk {
        segs,
        found: Vec::new(),
    };
    let (base, defaults) = (Value::Table(base.clone()), Value::Table(defaults.clone()));
    walk.node(Some(&base), Some(&defaults), 0, Vec::new())?;
    let kind = walk.found[0].1;
    Ok(Target {
        places: walk.found.into_iter().map(|(p, _)| p).collect(),
        kind,
    })
}

struct Walk<'k> {
    segs: Vec<&'k str>,
    found: Vec<(Place, Kind)>,
}

impl Walk<'_> {
    /// The key's parts up to (not including) part `at`, for messages.
    fn prefix(&self, at: usize) -> String {
        match at {
            0 => "the scenario".into(),
            _ => format!("`{}`", self.segs[..at].join(".")),
        }
    }

    /// Follows parts `at..` from the node at `place` (`base` as written, `def` with defaults).
    fn node(
        &mut self,
        base: Option<&Value>,
        def: Option<&Value>,
        at: usize,
        place: Place,
    ) -> Result<(), KeyError> {
        let Some(node) = base.or(def) else {
            unreachable!("a place is walked only where the scenario or its defaults have it")
        };
        if at == self.segs.len() {
            return self.leaf(node, at, place);
        }
        match node {
            Value::Table(_) => self.table(base, def, at, place),
            Value::Array(_) => self.array(base, def, at, place),
            _ => Err(refuse(
                format!(
                    "{} is a value, which has no part `{}`",
                    self.prefix(at),
                    self.segs[at]
                ),
                format!("end the key at {}", self.prefix(at)),
            )),
        }
    }

    fn leaf(&mut self, node: &Value, at: usize, place: Place) -> Result<(), KeyError> {
        match (Kind::of(node), node) {
            (Some(kind), _) => {
                self.found.push((place, kind));
                Ok(())
            }
            (None, Value::Table(t)) => Err(refuse(
                format!("{} is a table, not a value", self.prefix(at)),
                format!("add one of its keys: {}", keys_of(Some(t), None)),
            )),
            (None, Value::Array(a)) => Err(refuse(
                format!("{} is a list, not a value", self.prefix(at)),
                format!("add an index (0 to {}) or `*`", a.len().saturating_sub(1)),
            )),
            (None, _) => Err(refuse(
                format!("{} is a date, which --set cannot sweep", self.prefix(at)),
                "sweep another key".into(),
            )),
        }
    }

    fn table(
        &mut self,
        base: Option<&Value>,
        def: Option<&Value>,
        at: usize,
        mut place: Place,
    ) -> Result<(), KeyError> {
        let seg = self.segs[at];
        let (bt, dt) = (
            base.and_then(Value::as_table),
            def.and_then(Value::as_table),
        );
        let (b, d) = (bt.and_then(|t| t.get(seg)), dt.and_then(|t| t.get(seg)));
        if b.is_none() && d.is_none() {
            return Err(refuse(
                format!("{} has no key `{seg}`", self.prefix(at)),
                format!("use one of its keys: {}", keys_of(bt, dt)),
            ));
        }
        place.push(Step::Key(seg.to_string()));
        self.node(b, d, at + 1, place)
    }

    fn array(
        &mut self,
        base: Option<&Value>,
        def: Option<&Value>,
        at: usize,
        place: Place,
    ) -> Result<(), KeyError> {
        let (ba, da) = (
            base.and_then(Value::as_array),
            def.and_then(Value::as_array),
        );
        let len = ba.or(da).map_or(0, Vec::len);
        let elem = |i: usize| (ba.and_then(|a| a.get(i)), da.and_then(|a| a.get(i)));
        let at_index = |mut place: Place, i: usize| {
            place.push(Step::Index(i));
            place
        };
        let seg = self.segs[at];
        if seg == "*" {
            if len == 0 {
                return Err(refuse(
                    format!("{} is empty: `*` addresses nothing", self.prefix(at)),
                    "add elements to the scenario first, or sweep another key".into(),
                ));
            }
            for i in 0..len {
                let (b, d) = elem(i);
                self.node(b, d, at + 1, at_index(place.clone(), i))?;
            }
            return Ok(());
        }
        if let Ok(i) = seg.parse::<usize>() {
            if i >= len {
                return Err(refuse(
                    format!(
                        "index {i} is out of range: {} has {len} element(s)",
                        self.prefix(at)
                    ),
                    match len {
                        0 => "add elements to the scenario first, or sweep another key".into(),
                        _ => format!("use an index from 0 to {}, or `*`", len - 1),
                    },
                ));
            }
            let (b, d) = elem(i);
            return self.node(b, d, at + 1, at_index(place, i));
        }
        // By name; a name may itself hold dots, so the longest run of parts that is one wins.
        let names: Vec<Option<&str>> = (0..len)
            .map(|i| {
                let (b, d) = elem(i);
                b.or(d).and_then(|v| v.get("name")).and_then(Value::as_str)
            })
            .collect();
        for end in (at + 1..=self.segs.len()).rev() {
            let candidate = self.segs[at..end].join(".");
            if let Some(i) = names.iter().position(|n| *n == Some(candidate.as_str())) {
                let (b, d) = elem(i);
                return self.node(b, d, end, at_index(place, i));
            }
        }
        let named: Vec<&str> = names.iter().flatten().copied().collect();
        Err(refuse(
            format!("{} has no element named `{seg}`", self.prefix(at)),
            match (named.is_empty(), len) {
                (_, 0) => "add elements to the scenario first, or sweep another key".into(),
                (true, _) => format!("use an index from 0 to {}, or `*`", len - 1),
                (false, _) => format!(
                    "use a name ({}), an index from 0 to {}, or `*`",
                    named.join(", "),
                    len - 1
                ),
            },
        ))
    }
}

/// The keys of a table as written and with its defaults, for a message.
fn keys_of(base: Option<&Table>, def: Option<&Table>) -> String {
    let mut keys: Vec<&str> = Vec::new();
    for t in [base, def].into_iter().flatten() {
        for k in t.keys() {
            if !keys.contains(&k.as_str()) {
                keys.push(k);
            }
        }
    }
    keys.join(", ")
}

/// One value given for a key of `kind`; an integer literal is a fine number.
pub fn parse_value(text: &str, kind: Kind) -> Result<Value, KeyError> {
    let wrong = || {
        refuse(
            format!("value `{text}` is not {}", kind.name()),
            format!("give {} for this key", kind.name()),
        )
    };
    match kind {
        Kind::Integer => text.parse::<i64>().map(Value::Integer).map_err(|_| wrong()),
        // A non-finite number parses; the scenario's own checks refuse it where it is wrong.
        Kind::Float => text.parse::<f64>().map(Value::Float).map_err(|_| wrong()),
        Kind::Boolean => match text {
            "true" => Ok(Value::Boolean(true)),
            "false" => Ok(Value::Boolean(false)),
            _ => Err(wrong()),
        },
        Kind::String => {
            let unquoted = text
                .strip_prefix('"')
                .and_then(|t| t.strip_suffix('"'))
                .unwrap_or(text);
            Ok(Value::String(unquoted.to_string()))
        }
    }
}

/// The text of a value as the sweep's table writes it: what reads back to the same value.
pub fn value_text(v: &Value) -> String {
    match v {
        Value::Float(f) => lbcs::rundir::num(*f),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Writes `value` at `place` in `doc`, creating what the file left to its defaults on the way
/// (a table empty, a list as the defaults have it).
pub fn assign(doc: &mut Value, place: &[Step], value: Value, defaults: &Value) {
    let mut node = doc;
    let mut def = Some(defaults);
    for step in place {
        let def_child = def.and_then(|d| match step {
            Step::Key(k) => d.get(k.as_str()),
            Step::Index(i) => d.get(*i),
        });
        node = match (step, node) {
            (Step::Key(k), Value::Table(t)) => {
                t.entry(k.clone()).or_insert_with(|| match def_child {
                    Some(Value::Array(a)) => Value::Array(a.clone()),
                    _ => Value::Table(Table::new()),
                })
            }
            (Step::Index(i), Value::Array(a)) if *i < a.len() => &mut a[*i],
            _ => unreachable!("places come from `resolve` on this document"),
        };
        def = def_child;
    }
    *node = value;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(text: &str) -> Table {
        toml::from_str(text).expect("test TOML")
    }

    const BASE: &str = r#"
seed = 1
[time]
dt = 0.05
[[swarm]]
name = "red"
gains = { alpha = 50.0 }
[[swarm]]
name = "b.lue"
gains = { alpha = 50.0 }
[[obstacle]]
center = [30.0, 30.0]
radius = 4.0
"#;
    const DEFAULTS: &str = r#"
seed = 1
[time]
dt = 0.05
integrator = "rk4"
[[swarm]]
name = "red"
gains = { alpha = 50.0, beta = 10.0 }
[[swarm]]
name = "b.lue"
gains = { alpha = 50.0, beta = 10.0 }
[[obstacle]]
center = [30.0, 30.0]
radius = 4.0
[supervision]
max_restarts = 3
"#;

    fn places(key: &str) -> Result<Vec<String>, KeyError> {
        resolve(key, &doc(BASE), &doc(DEFAULTS))
            .map(|t| t.places.iter().map(|p| place_text(p)).collect())
    }

    #[test]
    fn keys_address_tables_names_indices_and_every_element() {
        assert_eq!(places("seed").unwrap(), ["seed"]);
        assert_eq!(places("time.dt").unwrap(), ["time.dt"]);
        assert_eq!(
            places("swarm.red.gains.alpha").unwrap(),
            ["swarm[0].gains.alpha"]
        );
        assert_eq!(
            places("swarm.b.lue.gains.alpha").unwrap(),
            ["swarm[1].gains.alpha"]
        );
        assert_eq!(
            places("swarm.*.gains.alpha").unwrap(),
            ["swarm[0].gains.alpha", "swarm[1].gains.alpha"]
        );
        assert_eq!(places("obstacle.0.radius").unwrap(), ["obstacle[0].radius"]);
        assert_eq!(
            places("obstacle.0.center.1").unwrap(),
            ["obstacle[0].center[1]"]
        );
        // Left to the defaults by the file, still a value of the scenario.
        assert_eq!(
            places("supervision.max_restarts").unwrap(),
            ["supervision.max_restarts"]
        );
        assert_eq!(
            places("swarm.1.gains.beta").unwrap(),
            ["swarm[1].gains.beta"]
        );
    }

    #[test]
    fn a_key_that_addresses_nothing_says_what_there_is() {
        let e = places("time.dtt").unwrap_err();
        assert_eq!(e.what, "`time` has no key `dtt`");
        assert!(e.fix.contains("dt, integrator"), "{}", e.fix);
        let e = places("swarm.green.count").unwrap_err();
        assert!(e.what.contains("no element named `green`"), "{}", e.what);
        assert!(e.fix.contains("red, b.lue"), "{}", e.fix);
        assert!(
            places("obstacle.1.radius")
                .unwrap_err()
                .what
                .contains("out of range")
        );
        assert!(
            places("swarm.red.gains")
                .unwrap_err()
                .what
                .contains("is a table")
        );
        assert!(places("seed.x").unwrap_err().what.contains("is a value"));
        assert!(places("time..dt").is_err());
        assert!(
            places("nothing")
                .unwrap_err()
                .what
                .contains("the scenario has no key")
        );
    }

    #[test]
    fn values_must_have_the_type_of_the_key_and_integers_are_numbers() {
        assert_eq!(parse_value("3", Kind::Float).unwrap(), Value::Float(3.0));
        assert_eq!(
            parse_value("1e-3", Kind::Float).unwrap(),
            Value::Float(1e-3)
        );
        assert_eq!(parse_value("7", Kind::Integer).unwrap(), Value::Integer(7));
        assert!(parse_value("7.5", Kind::Integer).is_err());
        assert!(parse_value("abc", Kind::Float).is_err());
        assert!(parse_value("yes", Kind::Boolean).is_err());
        assert_eq!(
            parse_value("\"euler\"", Kind::String).unwrap(),
            Value::String("euler".into())
        );
        let e = parse_value("x", Kind::Integer).unwrap_err();
        assert_eq!(e.what, "value `x` is not an integer");
    }

    #[test]
    fn assigning_creates_what_the_file_left_to_its_defaults() {
        let mut d = Value::Table(doc(BASE));
        let defaults = Value::Table(doc(DEFAULTS));
        let t = resolve("supervision.max_restarts", &doc(BASE), &doc(DEFAULTS)).unwrap();
        assign(&mut d, &t.places[0], Value::Integer(7), &defaults);
        let t = resolve("swarm.*.gains.alpha", &doc(BASE), &doc(DEFAULTS)).unwrap();
        for p in &t.places {
            assign(&mut d, p, Value::Float(25.0), &defaults);
        }
        assert_eq!(d["supervision"]["max_restarts"].as_integer(), Some(7));
        assert_eq!(d["swarm"][1]["gains"]["alpha"].as_float(), Some(25.0));
        assert_eq!(d["swarm"][1]["name"].as_str(), Some("b.lue"));
    }
}
