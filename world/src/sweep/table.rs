//! `sweep.csv`: one row per point of the plan, in index order, rewritten whole (a temporary
//! file renamed over it) after every finished point, so that it is consistent whenever the
//! sweep stops. The rows are kept as text: a row's verdict is read back from its columns the
//! same way by the sweep, by `merge` and by the plot.

use std::collections::BTreeMap;
use std::path::Path;

use lbcs::error::{Failure, io_failure};
use lbcs::rundir::{Closest, num};

use super::record::Record;

pub const SWEEP_CSV: &str = "sweep.csv";

/// The columns of the outcome of one run (after the swept values and the seed).
const CLEARANCES: [&str; 3] = [
    "clearance.within_swarm",
    "clearance.between_swarms",
    "clearance.obstacle",
];
const CHAOS_COLUMNS: [&str; 5] = [
    "chaos_exit_code",
    "chaos_verdict",
    "chaos_restarts",
    "chaos_faults",
    "identical",
];

/// The table: its header and the rows so far by index.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: BTreeMap<usize, Vec<String>>,
}

/// The header of a sweep over `keys`, of runs with `swarms`, with or without chaos twins.
pub fn header(keys: &[String], swarms: &[String], chaos: bool) -> Vec<String> {
    let mut h: Vec<String> = vec!["index".into(), "run".into()];
    h.extend(keys.iter().cloned());
    h.extend(
        ["seed", "exit_code", "verdict", "L_initial", "L_final"]
            .iter()
            .map(|s| s.to_string()),
    );
    h.extend(CLEARANCES.iter().map(|s| s.to_string()));
    h.extend(swarms.iter().map(|s| format!("arrival_t.{s}")));
    h.extend(
        ["steps", "wall_s", "restarts", "faults", "violations"]
            .iter()
            .map(|s| s.to_string()),
    );
    if chaos {
        h.extend(CHAOS_COLUMNS.iter().map(|s| s.to_string()));
    }
    h
}

/// What one row says, before it becomes text.
#[derive(Debug)]
pub struct RowInput<'a> {
    pub index: usize,
    pub run: &'a str,
    pub values: Vec<String>,
    pub seed: u64,
    pub swarms: &'a [String],
    pub plain: &'a Record,
    /// The faulted twin and whether its logs are the plain run's byte for byte.
    pub twin: Option<(&'a Record, bool)>,
}

fn gap(c: &Option<Closest>) -> String {
    c.map_or(String::new(), |c| num(c.gap))
}

/// A row's fields, in the order of [`header`].
pub fn row(r: &RowInput) -> Vec<String> {
    let mut f: Vec<String> = vec![r.index.to_string(), r.run.to_string()];
    f.extend(r.values.iter().cloned());
    f.push(r.seed.to_string());
    f.push(r.plain.exit_code.to_string());
    let s = r.plain.summary.as_ref();
    let verdict = |rec: &Record| {
        rec.verdict()
            .and_then(|v| serde_json::to_value(v).ok())
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| "none".into())
    };
    f.push(verdict(r.plain));
    let number = |v: Option<f64>| v.map_or(String::new(), num);
    f.push(number(s.map(|s| s.l_initial)));
    f.push(number(s.map(|s| s.l_final)));
    for c in [
        s.and_then(|s| s.clearance.within_swarm),
        s.and_then(|s| s.clearance.between_swarms),
        s.and_then(|s| s.clearance.obstacle),
    ] {
        f.push(gap(&c));
    }
    for name in r.swarms {
        let t = s
            .and_then(|s| s.arrival_t.get(name))
            .and_then(|v| v.as_f64());
        f.push(number(t));
    }
    let count = |v: Option<u64>| v.map_or(String::new(), |v| v.to_string());
    f.push(count(s.map(|s| s.steps)));
    f.push(number(s.map(|s| s.wall_s)));
    f.push(count(s.map(|s| s.restarts)));
    f.push(count(s.map(|s| s.faults)));
    f.push(count(s.map(|s| s.violations)));
    if let Some((twin, identical)) = r.twin {
        let t = twin.summary.as_ref();
        f.push(twin.exit_code.to_string());
        f.push(verdict(twin));
        f.push(count(t.map(|s| s.restarts)));
        f.push(count(t.map(|s| s.faults)));
        f.push(identical.to_string());
    }
    f
}

impl Table {
    pub fn new(header: Vec<String>) -> Table {
        Table {
            header,
            rows: BTreeMap::new(),
        }
    }

    pub fn column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// The field `name` of a row ("" where the table has no such column).
    pub fn field<'r>(&self, row: &'r [String], name: &str) -> &'r str {
        self.column(name)
            .and_then(|i| row.get(i))
            .map_or("", String::as_str)
    }

    /// Whether a row is a success: exit 0 and verdict ok, and with chaos a twin that is too
    /// and whose logs were identical.
    pub fn row_ok(&self, row: &[String]) -> bool {
        let plain = self.field(row, "exit_code") == "0" && self.field(row, "verdict") == "ok";
        let chaos = self.column("identical").is_none()
            || (self.field(row, "chaos_exit_code") == "0"
                && self.field(row, "chaos_verdict") == "ok"
                && self.field(row, "identical") == "true");
        plain && chaos
    }

    /// Writes the table to `path` through a temporary file renamed over it: a reader (or a
    /// sweep stopped now) sees the old table or the new one, never half of one.
    pub fn write(&self, path: &Path) -> Result<(), Failure> {
        let tmp = path.with_extension("csv.tmp");
        let fail =
            |e: csv::Error| Failure::runtime(format!("cannot write `{}`: {e}", tmp.display()));
        let mut w = csv::Writer::from_path(&tmp).map_err(fail)?;
        w.write_record(&self.header).map_err(fail)?;
        for row in self.rows.values() {
            w.write_record(row).map_err(fail)?;
        }
        w.flush().map_err(|e| io_failure("write", &tmp, e))?;
        drop(w);
        std::fs::rename(&tmp, path).map_err(|e| io_failure("replace", path, e))
    }

    /// Reads a table `write` wrote.
    pub fn read(path: &Path) -> Result<Table, Failure> {
        let bad = |e: &dyn std::fmt::Display| {
            Failure::bad_input(format!(
                "error: cannot read sweep table `{}`: {e}\n  fix: name a directory a sweep wrote",
                path.display()
            ))
        };
        let mut r = csv::Reader::from_path(path).map_err(|e| bad(&e))?;
        let header: Vec<String> = r
            .headers()
            .map_err(|e| bad(&e))?
            .iter()
            .map(str::to_string)
            .collect();
        let mut table = Table::new(header);
        for rec in r.records() {
            let rec = rec.map_err(|e| bad(&e))?;
            let row: Vec<String> = rec.iter().map(str::to_string).collect();
            let index = row
                .first()
                .and_then(|i| i.parse::<usize>().ok())
                .ok_or_else(|| bad(&format!("a row without an index: {row:?}")))?;
            table.rows.insert(index, row);
        }
        Ok(table)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lbcs::rundir::{Summary, Verdict};

    #[test]
    fn a_row_fills_every_column_and_reads_back_through_the_file() {
        let r = lbcs::scenario::load(None, &lbcs::scenario::Overrides::default()).unwrap();
        let mut s = Summary::without_logs("run", &r, Verdict::Ok, "", 1.5);
        s.l_initial = 375486.7;
        s.l_final = 0.04356415;
        s.clearance.between_swarms = Some(Closest {
            gap: 2.5,
            step: 3,
            t: 0.15,
        });
        s.arrival_t.insert("red".into(), serde_json::json!(5.0));
        let plain = Record {
            exit_code: 0,
            summary: Some(s),
        };
        let swarms = vec!["red".to_string(), "blue".to_string()];
        let h = header(&["swarm.*.gains.alpha".into()], &swarms, true);
        let f = row(&RowInput {
            index: 3,
            run: "003-alpha_25",
            values: vec!["25".into()],
            seed: 1,
            swarms: &swarms,
            plain: &plain,
            twin: Some((&plain, true)),
        });
        assert_eq!(h.len(), f.len());
        let mut t = Table::new(h);
        t.rows.insert(3, f);
        assert_eq!(t.field(&t.rows[&3], "L_final"), "0.04356415");
        assert_eq!(t.field(&t.rows[&3], "clearance.between_swarms"), "2.5");
        assert_eq!(t.field(&t.rows[&3], "clearance.obstacle"), "");
        assert_eq!(t.field(&t.rows[&3], "arrival_t.red"), "5.0");
        assert!(t.row_ok(&t.rows[&3]));
        let dir = std::env::temp_dir().join(format!("lbcs-sweep-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(SWEEP_CSV);
        t.write(&path).unwrap();
        assert_eq!(Table::read(&path).unwrap(), t);
        let mut bad = t.clone();
        bad.rows.get_mut(&3).unwrap()[t.column("identical").unwrap()] = "false".into();
        assert!(!bad.row_ok(&bad.rows[&3]));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
