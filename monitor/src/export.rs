//! `lbcs-monitor export`: a run directory as one MCAP file for Foxglove, made from the run
//! directory's files alone (as `plot` is), so any finished run can be exported later.
//!
//! Every message is JSON (`"json"` message encoding, JSON Schema schemas) and its log time is
//! the simulated time of its step in nanoseconds. The numbers are the logs' own: each value is
//! parsed from its CSV field and written in the shortest form that reads back as the same
//! double, so a reader gets the CSVs' bits; a value JSON cannot hold (an infinite clearance
//! when there is no obstacle) is `null`.
//!
//! | topic | schema | one message per |
//! |---|---|---|
//! | `/scene` | `foxglove.SceneUpdate` | step of `trajectory.csv`: every individual a disk of its radius, the targets, the obstacles |
//! | `/lyapunov` | `lbcs.Lyapunov` | row of `lyapunov.csv` |
//! | `/clearance` | `lbcs.Clearance` | row of `clearance.csv` |
//! | `/swarms/<name>` | `lbcs.Swarm` | row of `swarms.csv` of that swarm |
//! | `/events` | `foxglove.Log` | line of `events.jsonl` |
//!
//! The file's metadata records `scenario` (the resolved `scenario.toml`) and `meta` (the
//! run's `meta.json`, one entry per field).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use lbcs::error::{Failure, io_failure};
use lbcs::rundir::files::{
    CLEARANCE_CSV, CLEARANCE_HEADER, EVENTS_JSONL, LYAPUNOV_CSV, LYAPUNOV_HEADER, META_JSON,
    SCENARIO_TOML, SWARMS_CSV, SWARMS_HEADER, TRAJECTORY_CSV,
};
use lbcs::scenario::{self, Overrides, Resolved};
use mcap::records::{MessageHeader, Metadata};
use serde_json::{Value, json};

use crate::foxglove_schemas as schemas;
use crate::run_files::{field, read_csv};

/// The MCAP file a run directory exports to by default.
pub const RUN_MCAP: &str = "run.mcap";

/// What an export wrote: the file and the messages of each topic.
#[derive(Debug)]
pub struct Exported {
    pub path: PathBuf,
    pub messages: BTreeMap<String, u64>,
}

/// Writes the run directory `dir` as MCAP into `out` (default `dir/run.mcap`).
pub fn export(dir: &Path, out: Option<&Path>) -> Result<Exported, Failure> {
    let path = out.map_or_else(|| dir.join(RUN_MCAP), Path::to_path_buf);
    let r = scenario::load(Some(&dir.join(SCENARIO_TOML)), &Overrides::default())?;
    let file = File::create(&path).map_err(|e| io_failure("create", &path, e))?;
    let writer = mcap::WriteOptions::new()
        .compression(None)
        .library(format!("lbcs {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(|e| mcap_failure(&path, e))?;
    let mut mcap = Mcap {
        writer,
        path: path.clone(),
        channels: HashMap::new(),
        messages: BTreeMap::new(),
    };
    mcap.write_metadata(dir)?;
    let step_times = write_table(&mut mcap, dir, Table::LYAPUNOV)?;
    write_table(&mut mcap, dir, Table::CLEARANCE)?;
    write_swarms(&mut mcap, dir)?;
    write_scene(&mut mcap, dir, &r)?;
    write_events(&mut mcap, dir, &step_times)?;
    mcap.writer.finish().map_err(|e| mcap_failure(&path, e))?;
    Ok(Exported {
        path,
        messages: mcap.messages,
    })
}

fn mcap_failure(path: &Path, e: mcap::McapError) -> Failure {
    Failure::runtime(format!("cannot write `{}`: {e}", path.display()))
}

/// The file being written, its channels by topic and the messages written to each.
struct Mcap {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: HashMap<String, u16>,
    messages: BTreeMap<String, u64>,
}

impl Mcap {
    /// The channel of `topic`, added with its schema the first time.
    fn channel(&mut self, topic: &str, schema: &str, schema_json: &Value) -> Result<u16, Failure> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let data = schema_json.to_string();
        let fail = |e| mcap_failure(&self.path, e);
        let schema_id = self
            .writer
            .add_schema(schema, "jsonschema", data.as_bytes())
            .map_err(fail)?;
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(fail)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes `message` on `topic` at simulated time `t` (seconds).
    fn write(
        &mut self,
        topic: &str,
        schema: (&str, &Value),
        t: f64,
        message: &Value,
    ) -> Result<(), Failure> {
        let channel_id = self.channel(topic, schema.0, schema.1)?;
        let count = self.messages.entry(topic.to_string()).or_insert(0);
        let time = sim_time_ns(t);
        let header = MessageHeader {
            channel_id,
            sequence: *count as u32,
            log_time: time,
            publish_time: time,
        };
        *count += 1;
        let data = message.to_string();
        self.writer
            .write_to_known_channel(&header, data.as_bytes())
            .map_err(|e| mcap_failure(&self.path, e))
    }

    /// `scenario` and `meta`: what was run, by whom, where and when.
    fn write_metadata(&mut self, dir: &Path) -> Result<(), Failure> {
        let scenario = read_text(&dir.join(SCENARIO_TOML))?;
        let meta: Value = serde_json::from_str(&read_text(&dir.join(META_JSON))?)
            .map_err(|e| bad_file(META_JSON, e))?;
        let meta_entries: BTreeMap<String, String> = meta
            .as_object()
            .into_iter()
            .flatten()
            .map(|(k, v)| {
                (
                    k.clone(),
                    v.as_str().map_or_else(|| v.to_string(), str::to_string),
                )
            })
            .collect();
        for (name, metadata) in [
            (
                "scenario",
                BTreeMap::from([(SCENARIO_TOML.to_string(), scenario)]),
            ),
            ("meta", meta_entries),
        ] {
            let record = Metadata {
                name: name.into(),
                metadata,
            };
            self.writer
                .write_metadata(&record)
                .map_err(|e| mcap_failure(&self.path, e))?;
        }
        Ok(())
    }
}

fn read_text(path: &Path) -> Result<String, Failure> {
    std::fs::read_to_string(path)
        .map_err(|e| Failure::bad_input(format!("error: cannot read `{}`: {e}", path.display())))
}

fn bad_file(file: &str, e: impl std::fmt::Display) -> Failure {
    Failure::bad_input(format!("error: `{file}` is not a valid log: {e}"))
}

/// Simulated seconds as the MCAP log time, in nanoseconds.
fn sim_time_ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

/// A CSV value as a JSON number with the same bits (`null` where JSON has none).
fn number(rec: &csv::StringRecord, i: usize, file: &str) -> Result<Value, Failure> {
    let x: f64 = field(rec, i, file)?;
    Ok(serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number))
}

/// A per-step CSV log written one row a message, its columns the message's fields.
struct Table {
    file: &'static str,
    header: &'static [&'static str],
    topic: &'static str,
    schema: &'static str,
}

impl Table {
    const LYAPUNOV: Table = Table {
        file: LYAPUNOV_CSV,
        header: &LYAPUNOV_HEADER,
        topic: "/lyapunov",
        schema: "lbcs.Lyapunov",
    };
    const CLEARANCE: Table = Table {
        file: CLEARANCE_CSV,
        header: &CLEARANCE_HEADER,
        topic: "/clearance",
        schema: "lbcs.Clearance",
    };
}

/// Writes `table` (its first two columns `step` and `t`); returns each step's t.
fn write_table(mcap: &mut Mcap, dir: &Path, table: Table) -> Result<HashMap<u64, f64>, Failure> {
    let schema = schemas::numbers(table.schema, table.header);
    let mut step_times = HashMap::new();
    for rec in read_csv(dir, table.file)? {
        let step: u64 = field(&rec, 0, table.file)?;
        let t: f64 = field(&rec, 1, table.file)?;
        let mut message = serde_json::Map::new();
        message.insert("step".into(), json!(step));
        for (i, name) in table.header.iter().enumerate().skip(1) {
            message.insert((*name).into(), number(&rec, i, table.file)?);
        }
        mcap.write(
            table.topic,
            (table.schema, &schema),
            t,
            &Value::Object(message),
        )?;
        step_times.insert(step, t);
    }
    Ok(step_times)
}

/// `swarms.csv`, one topic per swarm: centroid, distance to the target, T.
fn write_swarms(mcap: &mut Mcap, dir: &Path) -> Result<(), Failure> {
    let columns = [
        SWARMS_HEADER[0],
        SWARMS_HEADER[1],
        SWARMS_HEADER[3],
        SWARMS_HEADER[4],
        SWARMS_HEADER[5],
        SWARMS_HEADER[6],
    ];
    let schema = schemas::numbers("lbcs.Swarm", &columns);
    for rec in read_csv(dir, SWARMS_CSV)? {
        let step: u64 = field(&rec, 0, SWARMS_CSV)?;
        let t: f64 = field(&rec, 1, SWARMS_CSV)?;
        let swarm: String = field(&rec, 2, SWARMS_CSV)?;
        let message = json!({
            "step": step,
            "t": number(&rec, 1, SWARMS_CSV)?,
            "cx": number(&rec, 3, SWARMS_CSV)?,
            "cy": number(&rec, 4, SWARMS_CSV)?,
            "target_distance": number(&rec, 5, SWARMS_CSV)?,
            "T": number(&rec, 6, SWARMS_CSV)?,
        });
        mcap.write(
            &format!("/swarms/{swarm}"),
            ("lbcs.Swarm", &schema),
            t,
            &message,
        )?;
    }
    Ok(())
}

/// `/scene`: one `SceneUpdate` per step of `trajectory.csv`.
fn write_scene(mcap: &mut Mcap, dir: &Path, r: &Resolved) -> Result<(), Failure> {
    let schema = schemas::scene_update();
    let names: Vec<&str> = r.scenario.swarm.iter().map(|s| s.name.as_str()).collect();
    let rows = read_csv(dir, TRAJECTORY_CSV)?;
    let mut i = 0;
    while i < rows.len() {
        let step: u64 = field(&rows[i], 0, TRAJECTORY_CSV)?;
        let t: f64 = field(&rows[i], 1, TRAJECTORY_CSV)?;
        let mut disks: Vec<Vec<Value>> = vec![Vec::new(); names.len()];
        while i < rows.len() && field::<u64>(&rows[i], 0, TRAJECTORY_CSV)? == step {
            let rec = &rows[i];
            let swarm: String = field(rec, 2, TRAJECTORY_CSV)?;
            let k = names.iter().position(|n| *n == swarm).ok_or_else(|| {
                bad_file(
                    TRAJECTORY_CSV,
                    format!("swarm `{swarm}` is not in the scenario"),
                )
            })?;
            let (x, y) = (
                number(rec, 4, TRAJECTORY_CSV)?,
                number(rec, 5, TRAJECTORY_CSV)?,
            );
            disks[k].push(schemas::disk(
                x,
                y,
                r.scenario.swarm[k].radius,
                swarm_rgba(k, 1.0),
            ));
            i += 1;
        }
        let stamp = schemas::time(sim_time_ns(t));
        let mut entities: Vec<Value> = names
            .iter()
            .zip(disks)
            .map(|(name, cylinders)| schemas::entity(&format!("swarm/{name}"), &stamp, cylinders))
            .collect();
        entities.extend(fixed_entities(r, &stamp));
        let update = json!({ "deletions": [], "entities": entities });
        mcap.write("/scene", ("foxglove.SceneUpdate", &schema), t, &update)?;
    }
    Ok(())
}

/// The targets (translucent, in their swarm's colour) and the obstacles (grey).
fn fixed_entities(r: &Resolved, stamp: &Value) -> Vec<Value> {
    let targets = r
        .scenario
        .swarm
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let [x, y] = s.target.center;
            schemas::disk(json!(x), json!(y), s.target.radius, swarm_rgba(k, 0.25))
        })
        .collect();
    let obstacles = r
        .scenario
        .obstacle
        .iter()
        .map(|o| {
            let [x, y] = o.center;
            schemas::disk(json!(x), json!(y), o.radius, [0.5, 0.5, 0.5, 0.8])
        })
        .collect();
    vec![
        schemas::entity("targets", stamp, targets),
        schemas::entity("obstacles", stamp, obstacles),
    ]
}

fn swarm_rgba(k: usize, alpha: f64) -> [f64; 4] {
    let c = crate::plot::colour(k);
    [
        f64::from(c.0) / 255.0,
        f64::from(c.1) / 255.0,
        f64::from(c.2) / 255.0,
        alpha,
    ]
}

/// `/events`: each line of `events.jsonl` as a `foxglove.Log`, at the simulated time of its
/// step (its `t`, or the t logged for its `step`; 0 for events before the first step).
fn write_events(
    mcap: &mut Mcap,
    dir: &Path,
    step_times: &HashMap<u64, f64>,
) -> Result<(), Failure> {
    let schema = schemas::log();
    let text = read_text(&dir.join(EVENTS_JSONL)).unwrap_or_default();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let event: Value = serde_json::from_str(line).map_err(|e| bad_file(EVENTS_JSONL, e))?;
        let t = event["t"].as_f64().or_else(|| {
            event["step"]
                .as_u64()
                .and_then(|s| step_times.get(&s).copied())
        });
        let t = t.unwrap_or(0.0);
        let kind = event["kind"].as_str().unwrap_or("event");
        let message = event["message"]
            .as_str()
            .map_or_else(|| line.to_string(), str::to_string);
        let log = json!({
            "timestamp": schemas::time(sim_time_ns(t)),
            "level": log_level(kind),
            "message": message,
            "name": kind,
            "file": EVENTS_JSONL,
            "line": n + 1,
        });
        mcap.write("/events", ("foxglove.Log", &schema), t, &log)?;
    }
    Ok(())
}

/// foxglove.Log's levels: 2 INFO, 3 WARNING, 4 ERROR.
fn log_level(kind: &str) -> u8 {
    match kind {
        "violation" => 4,
        "process_lost" | "stall" | "world_lost" | "fault" => 3,
        _ => 2,
    }
}
