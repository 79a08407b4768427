//! The run directory of DESIGN §8: CSV logs, events, summary. The reference and the monitor
//! both log through [`RunLog`], so their files agree byte for byte when their inputs do.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::error::{Failure, io_failure};
use crate::model::{Evaluation, Model, SwarmPositions};
use crate::scenario::{Integrator, OnViolation, Resolved};

pub const LYAPUNOV_HEADER: [&str; 7] = ["step", "t", "L", "min_q", "min_w", "min_o", "max_speed"];
pub const SWARMS_HEADER: [&str; 7] = ["step", "t", "swarm", "cx", "cy", "target_distance", "T"];
pub const TRAJECTORY_HEADER: [&str; 8] = ["step", "t", "swarm", "id", "x", "y", "vx", "vy"];
pub const CLEARANCE_HEADER: [&str; 5] = ["step", "t", "within_swarm", "between_swarms", "obstacle"];
/// dopri5 runs only: one row per trial step, accepted or rejected.
pub const TRIALS_HEADER: [&str; 6] = ["trial", "t", "dt", "error", "accepted", "step"];

/// One trial step of a dopri5 run: its index, start time and size, the error norm the
/// controller judged, the verdict, and the accepted steps after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialRow {
    pub trial: u64,
    pub t: f64,
    pub dt: f64,
    pub error: f64,
    pub accepted: bool,
    pub step: u64,
}

/// Where a restarted monitor goes on (see [`RunLog::resume`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResumePoint {
    /// Steps below this one are logged; the monitor logs from here on.
    pub first_step: u64,
    /// dopri5: the trials logged so far, to replay the step controller; the monitor goes on
    /// with the trial after them.
    pub trials: Vec<TrialRow>,
}

/// How a run ended, as `summary.json` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Finished, no violation, every swarm arrived.
    Ok,
    /// Finished (or aborted on a violation) with a violation or a swarm that did not arrive.
    Failed,
    /// Lost a process or hit a timeout that supervision could not recover.
    Faulted,
    /// Stopped by Ctrl-C or SIGTERM.
    Interrupted,
}

impl Verdict {
    pub fn exit_code(self) -> i32 {
        use crate::error::exit;
        match self {
            Verdict::Ok => exit::OK,
            Verdict::Failed => exit::VERDICT_FAILED,
            Verdict::Faulted => exit::RUNTIME_FAULT,
            Verdict::Interrupted => exit::INTERRUPTED,
        }
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub verdict: Verdict,
    /// Why the verdict is not ok (empty when it is).
    pub reason: String,
    /// "reference" or "run".
    pub mode: String,
    pub integrator: String,
    pub dt: f64,
    /// Last step logged.
    pub steps: u64,
    /// Simulated time of the last step logged.
    pub t_end: f64,
    #[serde(rename = "L_initial", with = "nan_as_null")]
    pub l_initial: f64,
    #[serde(rename = "L_final", with = "nan_as_null")]
    pub l_final: f64,
    /// Largest (L_s − L_{s−1}) / |L_{s−1}| over the run; ≤ 0 means L never increased.
    #[serde(rename = "max_relative_L_increase", with = "nan_as_null")]
    pub max_relative_l_increase: f64,
    /// Collision-set minima over every logged step (null when the set is empty).
    pub min_q: Option<f64>,
    pub min_w: Option<f64>,
    pub min_o: Option<f64>,
    /// Distance of each centroid from its target at the last step, by swarm name.
    pub final_centroid_distance: serde_json::Map<String, Value>,
    /// Whether each centroid ended inside its target disk, by swarm name.
    pub arrived: serde_json::Map<String, Value>,
    /// Time of the first logged step with each centroid inside its target disk (null: never).
    pub arrival_t: serde_json::Map<String, Value>,
    /// The closest approach between disk edges over the run, as a length (negative: overlap),
    /// within a swarm, between swarms and to an obstacle, each with when it happened (null
    /// when the set is empty).
    pub clearance: Clearances,
    pub violations: u64,
    pub rounds: u64,
    pub wall_s: f64,
    pub rounds_per_s: f64,
    pub accepted_steps: u64,
    pub rejected_steps: u64,
    pub restarts: u64,
    pub faults: u64,
}

/// JSON has no NaN or infinity: such a value is written as `null` and read back as NaN, so
/// the summary of a run that went non-finite still reads back.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// [`Summary::clearance`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Clearances {
    pub within_swarm: Option<Closest>,
    pub between_swarms: Option<Closest>,
    pub obstacle: Option<Closest>,
}

/// A smallest gap and the first logged step where it occurred.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Closest {
    pub gap: f64,
    pub step: u64,
    pub t: f64,
}

impl Closest {
    /// Keeps the smaller gap; a NaN gap is reported as non-finite elsewhere, not here.
    fn update(slot: &mut Option<Closest>, gap: f64, step: u64, t: f64) {
        if gap.is_finite() && slot.is_none_or(|c| gap < c.gap) {
            *slot = Some(Closest { gap, step, t });
        }
    }
}

impl Summary {
    /// A summary for a run whose monitor left none (it was lost): what the world knows.
    pub fn without_logs(
        mode: &str,
        r: &Resolved,
        verdict: Verdict,
        reason: &str,
        wall_s: f64,
    ) -> Self {
        let names = r.scenario.swarm.iter().map(|s| s.name.clone());
        Summary {
            verdict,
            reason: reason.to_string(),
            mode: mode.to_string(),
            integrator: r.scenario.time.integrator.name().to_string(),
            dt: r.scenario.time.dt,
            steps: 0,
            t_end: 0.0,
            l_initial: f64::NAN,
            l_final: f64::NAN,
            max_relative_l_increase: f64::NAN,
            min_q: None,
            min_w: None,
            min_o: None,
            final_centroid_distance: names.clone().map(|n| (n, Value::Null)).collect(),
            arrived: names.clone().map(|n| (n, json!(false))).collect(),
            arrival_t: names.map(|n| (n, Value::Null)).collect(),
            clearance: Clearances::default(),
            violations: 0,
            rounds: 0,
            wall_s,
            rounds_per_s: 0.0,
            accepted_steps: 0,
            rejected_steps: 0,
            restarts: 0,
            faults: 0,
        }
    }
}

fn finite_or_none(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// What a logged step found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepCheck {
    pub violation: bool,
    /// True when `on_violation = "abort"` says the run must stop now.
    pub abort: bool,
}

/// Writes the logs of one run, step by step, and keeps what the summary needs.
#[derive(Debug)]
pub struct RunLog {
    dir: PathBuf,
    model: Model,
    names: Vec<String>,
    trajectory_every: u64,
    tolerance: f64,
    on_violation: OnViolation,
    lyapunov: csv::Writer<BufWriter<File>>,
    swarms: csv::Writer<BufWriter<File>>,
    trajectory: csv::Writer<BufWriter<File>>,
    clearance: csv::Writer<BufWriter<File>>,
    trials: Option<csv::Writer<BufWriter<File>>>,
    events: BufWriter<File>,
    last: Option<LastStep>,
    stats: Stats,
}

#[derive(Debug, Clone)]
struct LastStep {
    step: u64,
    t: f64,
    positions: Vec<SwarmPositions>,
    velocities: Vec<SwarmPositions>,
    trajectory_written: bool,
}

#[derive(Debug, Clone)]
struct Stats {
    steps_logged: u64,
    l_initial: f64,
    l_prev: f64,
    l_final: f64,
    max_rel_increase: f64,
    min_q: f64,
    min_w: f64,
    min_o: f64,
    violations: u64,
    first_violation: Option<String>,
    distances: Vec<f64>,
    arrived: Vec<bool>,
    arrival_t: Vec<Option<f64>>,
    clearance: Clearances,
}

/// Formats f64 so it reads back to the same value (shortest round trip).
pub fn num(v: f64) -> String {
    if v.is_finite() {
        ryu::Buffer::new().format_finite(v).to_string()
    } else if v.is_nan() {
        "NaN".into()
    } else if v > 0.0 {
        "inf".into()
    } else {
        "-inf".into()
    }
}

type CsvLog = csv::Writer<BufWriter<File>>;
/// Opens one CSV log of a run directory (created with its header, or reopened to append).
type OpenLog<'a> = dyn Fn(&Path, &[&str]) -> Result<CsvLog, Failure> + 'a;

fn csv_writer(path: &Path, header: &[&str]) -> Result<csv::Writer<BufWriter<File>>, Failure> {
    let file = File::create(path).map_err(|e| io_failure("create", path, e))?;
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(BufWriter::with_capacity(1 << 16, file));
    w.write_record(header)
        .map_err(|e| Failure::runtime(format!("cannot write `{}`: {e}", path.display())))?;
    Ok(w)
}

fn csv_err(file: &str, e: csv::Error) -> Failure {
    Failure::runtime(format!("cannot write {file}: {e}"))
}

impl RunLog {
    /// Creates the directory (if needed) and the log files, and writes `scenario.toml`.
    /// `meta.json` is written by the caller (see [`write_json`]) because only it knows its run.
    pub fn create(dir: &Path, resolved: &Resolved) -> Result<Self, Failure> {
        Self::create_in(dir, resolved, &csv_writer)
    }

    fn create_in(dir: &Path, resolved: &Resolved, open: &OpenLog) -> Result<Self, Failure> {
        std::fs::create_dir_all(dir).map_err(|e| io_failure("create directory", dir, e))?;
        let scenario_path = dir.join("scenario.toml");
        std::fs::write(&scenario_path, resolved.to_toml())
            .map_err(|e| io_failure("write", &scenario_path, e))?;
        let events_path = dir.join("events.jsonl");
        let events =
            File::create(&events_path).map_err(|e| io_failure("create", &events_path, e))?;
        let k = resolved.model.swarm_count();
        Ok(RunLog {
            dir: dir.to_path_buf(),
            model: resolved.model.clone(),
            names: resolved
                .scenario
                .swarm
                .iter()
                .map(|s| s.name.clone())
                .collect(),
            trajectory_every: resolved.scenario.monitor.trajectory_every,
            tolerance: resolved.scenario.monitor.lyapunov_tolerance,
            on_violation: resolved.scenario.monitor.on_violation,
            lyapunov: open(&dir.join("lyapunov.csv"), &LYAPUNOV_HEADER)?,
            swarms: open(&dir.join("swarms.csv"), &SWARMS_HEADER)?,
            trajectory: open(&dir.join("trajectory.csv"), &TRAJECTORY_HEADER)?,
            clearance: open(&dir.join("clearance.csv"), &CLEARANCE_HEADER)?,
            trials: match resolved.scenario.time.integrator {
                Integrator::Dopri5 => Some(open(&dir.join("trials.csv"), &TRIALS_HEADER)?),
                _ => None,
            },
            events: BufWriter::new(events),
            last: None,
            stats: Stats {
                steps_logged: 0,
                l_initial: f64::NAN,
                l_prev: f64::NAN,
                l_final: f64::NAN,
                max_rel_increase: f64::NEG_INFINITY,
                min_q: f64::INFINITY,
                min_w: f64::INFINITY,
                min_o: f64::INFINITY,
                violations: 0,
                first_violation: None,
                distances: vec![f64::NAN; k],
                arrived: vec![false; k],
                arrival_t: vec![None; k],
                clearance: Clearances::default(),
            },
        })
    }

    /// Reopens the logs of a run whose monitor was lost, for its successor: keeps every step
    /// before the last one that all logs hold completely, cuts everything after it (a
    /// partial line of a killed writer included), and rebuilds what the summary needs from
    /// the kept rows. Returns the log and where to go on ([`ResumePoint::first_step`] 0:
    /// start afresh). A dopri5 log goes back to the last trial whose steps are all logged;
    /// the trials before it replay the step controller.
    pub fn resume(dir: &Path, resolved: &Resolved) -> Result<(Self, ResumePoint), Failure> {
        let k = resolved.model.swarm_count();
        let lyap = LogFile::read(&dir.join("lyapunov.csv"))?;
        let swarms = LogFile::read(&dir.join("swarms.csv"))?;
        let clear = LogFile::read(&dir.join("clearance.csv"))?;
        let traj = LogFile::read(&dir.join("trajectory.csv"))?;
        // The last step that every per-step log has whole; it is logged again, so that the
        // successor holds its positions (and writes its trajectory rows) itself.
        let complete = [
            lyap.last_complete_step(1),
            swarms.last_complete_step(k),
            clear.last_complete_step(1),
        ]
        .into_iter()
        .min()
        .flatten();
        let trials_path = dir.join("trials.csv");
        let trials = match resolved.scenario.time.integrator {
            Integrator::Dopri5 => Some(LogFile::read(&trials_path)?),
            _ => None,
        };
        let (redo, kept_trials) = match &trials {
            None => (complete, Vec::new()),
            Some(log) => {
                let rows = trial_rows(log, &trials_path)?;
                // The last trial whose steps are all in the step logs is judged again: an
                // accepted one logs its step again, a rejected one logs nothing.
                match complete.and_then(|s| rows.iter().rposition(|row| row.step <= s)) {
                    Some(i) => {
                        let row = rows[i];
                        let first = if row.accepted { row.step } else { row.step + 1 };
                        (Some(first), rows[..i].to_vec())
                    }
                    None => (None, Vec::new()),
                }
            }
        };
        let Some(redo) = redo else {
            return Ok((Self::create(dir, resolved)?, ResumePoint::default()));
        };
        let keep = |step: u64| step < redo;
        let kept_trial_count = kept_trials.len() as u64;
        let events_path = dir.join("events.jsonl");
        let events_text = std::fs::read_to_string(&events_path).unwrap_or_default();
        let mut log = Self::create_appending(dir, resolved, |name| match name {
            "lyapunov.csv" => lyap.cut(keep),
            "swarms.csv" => swarms.cut(keep),
            "clearance.csv" => clear.cut(keep),
            "trials.csv" => trials
                .as_ref()
                .map_or(0, |t| t.cut(|trial| trial < kept_trial_count)),
            _ => traj.cut(keep),
        })?;
        let mut kept_events = String::new();
        for line in events_text
            .split_inclusive('\n')
            .filter(|l| l.ends_with('\n'))
        {
            let Ok(ev) = serde_json::from_str::<Value>(line) else {
                continue;
            };
            if ev["step"].as_u64().is_some_and(keep) {
                kept_events.push_str(line);
                if ev["kind"] == "violation" {
                    log.stats.violations += 1;
                    if log.stats.first_violation.is_none() {
                        let msg = ev["message"].as_str().unwrap_or("violation");
                        log.stats.first_violation =
                            Some(format!("step {} (t = {}): {msg}", ev["step"], ev["t"]));
                    }
                }
            }
        }
        std::fs::write(&events_path, kept_events)
            .map_err(|e| io_failure("write", &events_path, e))?;
        let events = std::fs::OpenOptions::new()
            .append(true)
            .open(&events_path)
            .map_err(|e| io_failure("open", &events_path, e))?;
        log.events = BufWriter::new(events);

        // What check_step and log_step would have gathered over the kept steps.
        let f = |row: &[&str], i: usize| {
            row.get(i)
                .map_or(f64::NAN, |v| v.parse().unwrap_or(f64::NAN))
        };
        for (_, fields) in lyap.rows().filter(|r| r.0 < redo) {
            let (l, q, w, o) = (f(&fields, 2), f(&fields, 3), f(&fields, 4), f(&fields, 5));
            let st = &mut log.stats;
            if st.steps_logged == 0 {
                st.l_initial = l;
            } else if st.l_prev.is_finite() && l.is_finite() {
                st.max_rel_increase = st.max_rel_increase.max((l - st.l_prev) / st.l_prev.abs());
            }
            st.steps_logged += 1;
            st.l_prev = l;
            st.l_final = l;
            st.min_q = st.min_q.min(q);
            st.min_w = st.min_w.min(w);
            st.min_o = st.min_o.min(o);
        }
        for (_, fields) in swarms.rows().filter(|r| r.0 < redo) {
            let Some(sw) = log
                .names
                .iter()
                .position(|name| fields.get(2) == Some(&name.as_str()))
            else {
                continue;
            };
            let t = f(&fields, 1);
            let centroid = nalgebra::Vector2::new(f(&fields, 3), f(&fields, 4));
            let arrived = log.model.arrived(sw, centroid);
            log.stats.distances[sw] = f(&fields, 5);
            log.stats.arrived[sw] = arrived;
            if arrived && log.stats.arrival_t[sw].is_none() {
                log.stats.arrival_t[sw] = Some(t);
            }
        }
        for (step, fields) in clear.rows().filter(|r| r.0 < redo) {
            let t = f(&fields, 1);
            let c = &mut log.stats.clearance;
            Closest::update(&mut c.within_swarm, f(&fields, 2), step, t);
            Closest::update(&mut c.between_swarms, f(&fields, 3), step, t);
            Closest::update(&mut c.obstacle, f(&fields, 4), step, t);
        }
        Ok((
            log,
            ResumePoint {
                first_step: redo,
                trials: kept_trials,
            },
        ))
    }

    /// Like [`RunLog::create`], but the CSV logs keep the first `keep(name)` bytes of their
    /// current content (header included) and are appended to.
    fn create_appending(
        dir: &Path,
        resolved: &Resolved,
        keep: impl Fn(&str) -> u64,
    ) -> Result<Self, Failure> {
        let mut log = Self::create_in(dir, resolved, &|path: &Path, header: &[&str]| {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let file = std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(|e| io_failure("open", path, e))?;
            file.set_len(keep(name))
                .map_err(|e| io_failure("truncate", path, e))?;
            drop(file);
            let file = std::fs::OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(|e| io_failure("open", path, e))?;
            // The header is in the kept bytes already.
            let _ = header;
            Ok(csv::WriterBuilder::new()
                .has_headers(false)
                .from_writer(BufWriter::with_capacity(1 << 16, file)))
        })?;
        log.events = BufWriter::new(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join("events.jsonl"))
                .map_err(|e| io_failure("open", &dir.join("events.jsonl"), e))?,
        );
        Ok(log)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn steps_logged(&self) -> u64 {
        self.stats.steps_logged
    }

    /// Logs one step: its positions and the evaluation at those positions.
    pub fn log_step(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        eval: &Evaluation,
    ) -> Result<StepCheck, Failure> {
        let step_s = step.to_string();
        let t_s = num(t);
        let max_speed = eval.max_speed();
        let row = [
            step_s.as_str(),
            t_s.as_str(),
            &num(eval.lyapunov),
            &num(eval.min_q),
            &num(eval.min_w),
            &num(eval.min_o),
            &num(max_speed),
        ];
        self.lyapunov
            .write_record(row)
            .map_err(|e| csv_err("lyapunov.csv", e))?;
        for (k, sw) in eval.swarms.iter().enumerate() {
            let dist = (sw.centroid - self.model.swarms[k].target).norm();
            let row = [
                step_s.as_str(),
                t_s.as_str(),
                self.names[k].as_str(),
                &num(sw.centroid.x),
                &num(sw.centroid.y),
                &num(dist),
                &num(sw.t),
            ];
            self.swarms
                .write_record(row)
                .map_err(|e| csv_err("swarms.csv", e))?;
            let arrived = self.model.arrived(k, sw.centroid);
            self.stats.distances[k] = dist;
            self.stats.arrived[k] = arrived;
            if arrived && self.stats.arrival_t[k].is_none() {
                self.stats.arrival_t[k] = Some(t);
            }
        }
        self.clearance
            .write_record([
                step_s.as_str(),
                t_s.as_str(),
                &num(eval.gap_q),
                &num(eval.gap_w),
                &num(eval.gap_o),
            ])
            .map_err(|e| csv_err("clearance.csv", e))?;
        let c = &mut self.stats.clearance;
        Closest::update(&mut c.within_swarm, eval.gap_q, step, t);
        Closest::update(&mut c.between_swarms, eval.gap_w, step, t);
        Closest::update(&mut c.obstacle, eval.gap_o, step, t);
        let write_traj = step.is_multiple_of(self.trajectory_every);
        if write_traj {
            self.write_trajectory(step, t, positions, &eval.velocities)?;
        }
        match &mut self.last {
            Some(last) => {
                last.step = step;
                last.t = t;
                for (dst, src) in last.positions.iter_mut().zip(positions) {
                    dst.clone_from(src);
                }
                for (dst, src) in last.velocities.iter_mut().zip(&eval.velocities) {
                    dst.clone_from(src);
                }
                last.trajectory_written = write_traj;
            }
            None => {
                self.last = Some(LastStep {
                    step,
                    t,
                    positions: positions.to_vec(),
                    velocities: eval.velocities.clone(),
                    trajectory_written: write_traj,
                })
            }
        }
        self.check_step(step, t, positions, eval)
    }

    fn write_trajectory(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        velocities: &[SwarmPositions],
    ) -> Result<(), Failure> {
        let step_s = step.to_string();
        let t_s = num(t);
        for (k, (pos, vel)) in positions.iter().zip(velocities).enumerate() {
            for i in 0..pos.len() {
                let row = [
                    step_s.clone(),
                    t_s.clone(),
                    self.names[k].clone(),
                    i.to_string(),
                    num(pos.xs[i]),
                    num(pos.ys[i]),
                    num(vel.xs[i]),
                    num(vel.ys[i]),
                ];
                self.trajectory
                    .write_record(&row)
                    .map_err(|e| csv_err("trajectory.csv", e))?;
            }
        }
        Ok(())
    }

    fn check_step(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        eval: &Evaluation,
    ) -> Result<StepCheck, Failure> {
        let violations_before = self.stats.violations;
        let s = &mut self.stats;
        let l = eval.lyapunov;
        if s.steps_logged == 0 {
            s.l_initial = l;
        } else if s.l_prev.is_finite() && l.is_finite() {
            let rel = (l - s.l_prev) / s.l_prev.abs();
            s.max_rel_increase = s.max_rel_increase.max(rel);
            if rel > self.tolerance {
                let ev = json!({
                    "kind": "violation", "set": "L", "step": step, "t": t,
                    "value": l, "previous": s.l_prev, "relative_increase": rel,
                    "tolerance": self.tolerance,
                    "message": format!("L rose by a relative {rel:e} (tolerance {:e})", self.tolerance),
                });
                self.record_violation(ev)?;
            }
        }
        let s = &mut self.stats;
        s.steps_logged += 1;
        s.l_prev = l;
        s.l_final = l;
        s.min_q = s.min_q.min(eval.min_q);
        s.min_w = s.min_w.min(eval.min_w);
        s.min_o = s.min_o.min(eval.min_o);

        let finite = l.is_finite()
            && positions.iter().all(SwarmPositions::all_finite)
            && eval.velocities.iter().all(SwarmPositions::all_finite);
        if !finite {
            let ev = json!({
                "kind": "violation", "set": "non_finite", "step": step, "t": t,
                "value": l,
                "individuals": self.non_finite_individuals(positions, eval),
                "message": "a position, velocity or L is not finite",
            });
            self.record_violation(ev)?;
        }
        let outside = eval.min_q <= 0.0 || eval.min_w <= 0.0 || eval.min_o <= 0.0;
        if outside {
            for c in self.model.contacts(positions) {
                let second = if c.set == "O" {
                    json!({ "obstacle": c.swarm_b })
                } else {
                    json!({ "swarm": self.names[c.swarm_b], "id": c.id_b })
                };
                let ev = json!({
                    "kind": "violation", "set": c.set, "step": step, "t": t, "value": c.value,
                    "individuals": [ { "swarm": self.names[c.swarm_a], "id": c.id_a }, second ],
                    "message": format!("{} = {} ≤ 0: the disks overlap", c.set, c.value),
                });
                self.record_violation(ev)?;
            }
        }
        let violation = self.stats.violations > violations_before;
        Ok(StepCheck {
            violation,
            abort: violation && self.on_violation == OnViolation::Abort,
        })
    }

    fn non_finite_individuals(&self, positions: &[SwarmPositions], eval: &Evaluation) -> Value {
        let mut out = Vec::new();
        for (k, (p, v)) in positions.iter().zip(&eval.velocities).enumerate() {
            for i in 0..p.len() {
                let ok = p.xs[i].is_finite()
                    && p.ys[i].is_finite()
                    && v.xs[i].is_finite()
                    && v.ys[i].is_finite();
                if !ok {
                    out.push(json!({ "swarm": self.names[k], "id": i }));
                }
            }
        }
        Value::Array(out)
    }

    fn record_violation(&mut self, ev: Value) -> Result<(), Failure> {
        self.stats.violations += 1;
        if self.stats.first_violation.is_none() {
            let msg = ev["message"].as_str().unwrap_or("violation").to_string();
            self.stats.first_violation =
                Some(format!("step {} (t = {}): {msg}", ev["step"], ev["t"]));
        }
        self.event(&ev)
    }

    /// Appends one line to `events.jsonl`.
    /// Logs one trial step of a dopri5 run (`trials.csv`); a no-op for other integrators.
    pub fn log_trial(&mut self, row: &TrialRow) -> Result<(), Failure> {
        let Some(w) = &mut self.trials else {
            return Ok(());
        };
        w.write_record([
            row.trial.to_string(),
            num(row.t),
            num(row.dt),
            num(row.error),
            u8::from(row.accepted).to_string(),
            row.step.to_string(),
        ])
        .map_err(|e| csv_err("trials.csv", e))
    }

    pub fn event(&mut self, ev: &Value) -> Result<(), Failure> {
        writeln!(self.events, "{ev}")
            .map_err(|e| io_failure("write", &self.dir.join("events.jsonl"), e))
    }

    /// Flushes every file (also on the way out of an interrupted run).
    pub fn flush(&mut self) -> Result<(), Failure> {
        let err = |e: std::io::Error| io_failure("flush logs in", &self.dir, e);
        // trials.csv first: a restarted monitor resumes from the trials, and one that finds
        // fewer trials than steps goes back further than it needs to, never too little.
        if let Some(trials) = &mut self.trials {
            trials.flush().map_err(err)?;
        }
        self.lyapunov.flush().map_err(err)?;
        self.swarms.flush().map_err(err)?;
        self.trajectory.flush().map_err(err)?;
        self.clearance.flush().map_err(err)?;
        self.events.flush().map_err(err)
    }

    /// Writes the last step's trajectory if it is not written yet, flushes everything and
    /// returns the summary for `outcome` (None: judge by the logs).
    pub fn finish(mut self, end: RunEnd) -> Result<Summary, Failure> {
        if let Some(last) = self.last.take() {
            if !last.trajectory_written {
                self.write_trajectory(last.step, last.t, &last.positions, &last.velocities)?;
            }
            self.last = Some(last);
        }
        self.flush()?;
        let s = &self.stats;
        let not_arrived: Vec<&str> = self
            .names
            .iter()
            .zip(&s.arrived)
            .filter(|(_, a)| !**a)
            .map(|(n, _)| n.as_str())
            .collect();
        let (verdict, reason) = match end.outcome {
            Outcome::Interrupted => (Verdict::Interrupted, end.reason.clone()),
            Outcome::Faulted => (Verdict::Faulted, end.reason.clone()),
            Outcome::Finished | Outcome::Aborted => {
                if let Some(v) = &s.first_violation {
                    (Verdict::Failed, format!("violation at {v}"))
                } else if !end.reason.is_empty() {
                    (Verdict::Failed, end.reason.clone())
                } else if !not_arrived.is_empty() {
                    (
                        Verdict::Failed,
                        format!("not arrived at the target: {}", not_arrived.join(", ")),
                    )
                } else {
                    (Verdict::Ok, String::new())
                }
            }
        };
        let last = self.last.as_ref();
        Ok(Summary {
            verdict,
            reason,
            mode: end.mode.clone(),
            integrator: end.integrator.clone(),
            dt: end.dt,
            steps: last.map_or(0, |l| l.step),
            t_end: last.map_or(0.0, |l| l.t),
            l_initial: s.l_initial,
            l_final: s.l_final,
            max_relative_l_increase: s.max_rel_increase,
            min_q: finite_or_none(s.min_q),
            min_w: finite_or_none(s.min_w),
            min_o: finite_or_none(s.min_o),
            final_centroid_distance: self
                .names
                .iter()
                .zip(&s.distances)
                .map(|(n, d)| (n.clone(), json!(d)))
                .collect(),
            arrived: self
                .names
                .iter()
                .zip(&s.arrived)
                .map(|(n, a)| (n.clone(), json!(a)))
                .collect(),
            arrival_t: self
                .names
                .iter()
                .zip(&s.arrival_t)
                .map(|(n, t)| (n.clone(), json!(t)))
                .collect(),
            clearance: s.clearance.clone(),
            violations: s.violations,
            rounds: end.rounds,
            wall_s: end.wall_s,
            rounds_per_s: if end.wall_s > 0.0 {
                end.rounds as f64 / end.wall_s
            } else {
                0.0
            },
            accepted_steps: end.accepted_steps,
            rejected_steps: end.rejected_steps,
            restarts: end.restarts,
            faults: end.faults,
        })
    }
}

/// How the driver (reference or monitor) saw the run end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Finished,
    /// Stopped early because `on_violation = "abort"` fired.
    Aborted,
    Faulted,
    Interrupted,
}

/// What the driver knows at the end that the logs do not.
#[derive(Debug, Clone)]
pub struct RunEnd {
    pub outcome: Outcome,
    pub reason: String,
    pub mode: String,
    pub integrator: String,
    pub dt: f64,
    pub rounds: u64,
    pub wall_s: f64,
    pub accepted_steps: u64,
    pub rejected_steps: u64,
    pub restarts: u64,
    pub faults: u64,
}

/// Writes pretty JSON plus a newline.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), Failure> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| Failure::runtime(format!("cannot encode `{}`: {e}", path.display())))?;
    text.push('\n');
    std::fs::write(path, text).map_err(|e| io_failure("write", path, e))
}

/// `meta.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Meta {
    pub run_id: String,
    pub version: String,
    pub mode: String,
    pub command_line: Vec<String>,
    pub host: String,
    pub start_time: String,
    pub scenario: String,
    pub integrator: String,
    pub dt: f64,
    pub swarms: usize,
    pub individuals: usize,
    /// The iceoryx2 `global.prefix` of a distributed run's domain (for `iox2` and other
    /// outside tools); absent for a reference run, which has none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iceoryx2_prefix: Option<String>,
    /// How a distributed run's agents and monitor are woken: `doorbells` (every process
    /// spawned by the world on one host, see `doorbell`) or `iceoryx2 events`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wake_ups: Option<String>,
    /// Where a distributed run's spawned agents ran: `spread` (one CPU each), `pack` (all on
    /// one CPU) or `scheduler` (not pinned); `lbcs-world run --placement`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub placement: Option<String>,
}

impl Meta {
    pub fn new(run_id: &str, mode: &str, resolved: &Resolved) -> Self {
        Meta {
            run_id: run_id.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            mode: mode.to_string(),
            command_line: std::env::args().collect(),
            host: hostname(),
            start_time: utc_timestamp(std::time::SystemTime::now(), true),
            scenario: resolved.scenario.name.clone(),
            integrator: resolved.scenario.time.integrator.name().to_string(),
            dt: resolved.scenario.time.dt,
            swarms: resolved.model.swarm_count(),
            individuals: resolved.model.individual_count(),
            iceoryx2_prefix: None,
            wake_ups: None,
            placement: None,
        }
    }
}

pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// UTC time as `2026-12-14T18:29:13Z` (`iso`) or `20261214T182913Z` (for directory names).
pub fn utc_timestamp(t: std::time::SystemTime, iso: bool) -> String {
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let (hh, mm, ss) = (rem / 3600, rem / 60 % 60, rem % 60);
    if iso {
        format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
    } else {
        format!("{y:04}{m:02}{d:02}T{hh:02}{mm:02}{ss:02}Z")
    }
}

/// `runs/<name>-<UTC timestamp>` under the current directory, made unique if it exists.
pub fn default_run_dir(name: &str) -> PathBuf {
    let base = PathBuf::from("runs").join(format!(
        "{name}-{}",
        utc_timestamp(std::time::SystemTime::now(), false)
    ));
    if !base.exists() {
        return base;
    }
    (2..)
        .map(|i| PathBuf::from(format!("{}-{i}", base.display())))
        .find(|p| !p.exists())
        .unwrap_or(base)
}

/// The whole rows of `trials.csv`, which must number the trials 0, 1, 2, …
fn trial_rows(log: &LogFile, path: &Path) -> Result<Vec<TrialRow>, Failure> {
    let bad = |i: usize| {
        Failure::runtime(format!(
            "error: cannot resume from `{}`: row {} is not a trial row",
            path.display(),
            i + 1
        ))
    };
    log.rows()
        .enumerate()
        .map(|(i, (trial, fields))| {
            let f = |j: usize| fields.get(j).and_then(|v| v.parse::<f64>().ok());
            let row = TrialRow {
                trial,
                t: f(1).ok_or_else(|| bad(i))?,
                dt: f(2).ok_or_else(|| bad(i))?,
                error: f(3).ok_or_else(|| bad(i))?,
                accepted: fields.get(4) == Some(&"1"),
                step: fields
                    .get(5)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| bad(i))?,
            };
            if trial != i as u64 {
                return Err(bad(i));
            }
            Ok(row)
        })
        .collect()
}

/// A CSV log as a killed writer left it: whole lines only, each with its step.
struct LogFile {
    text: String,
    /// Byte offset after each whole line (the header's first), with the line's step.
    lines: Vec<(u64, usize)>,
    header_end: usize,
}

impl LogFile {
    fn read(path: &Path) -> Result<Self, Failure> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(io_failure("read", path, e)),
        };
        let header_end = text.find('\n').map_or(0, |i| i + 1);
        let mut lines = Vec::new();
        let mut at = header_end;
        for line in text[header_end..].split_inclusive('\n') {
            if !line.ends_with('\n') {
                break;
            }
            at += line.len();
            match line.split(',').next().and_then(|s| s.parse().ok()) {
                Some(step) => lines.push((step, at)),
                None => break,
            }
        }
        Ok(LogFile {
            text,
            lines,
            header_end,
        })
    }

    /// The last step with `rows` whole lines.
    fn last_complete_step(&self, rows: usize) -> Option<u64> {
        let mut best = None;
        let mut i = 0;
        while i < self.lines.len() {
            let step = self.lines[i].0;
            let j = self.lines[i..].iter().take_while(|l| l.0 == step).count();
            if j >= rows {
                best = Some(step);
            }
            i += j;
        }
        best
    }

    /// Bytes to keep: the header and every line whose step `keep` accepts, up to the first
    /// it does not.
    fn cut(&self, keep: impl Fn(u64) -> bool) -> u64 {
        let mut end = self.header_end;
        for &(step, at) in &self.lines {
            if !keep(step) {
                break;
            }
            end = at;
        }
        end as u64
    }

    fn rows(&self) -> impl Iterator<Item = (u64, Vec<&str>)> {
        let mut start = self.header_end;
        self.lines.iter().map(move |&(step, at)| {
            let line = self.text[start..at].trim_end_matches('\n');
            start = at;
            (step, line.split(',').collect())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps() {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_797_272_953);
        assert_eq!(utc_timestamp(t, true), "2026-12-14T18:29:13Z");
        assert_eq!(utc_timestamp(t, false), "20261214T182913Z");
        // A leap day and the epoch.
        let leap = std::time::UNIX_EPOCH + std::time::Duration::from_secs(951_782_400);
        assert_eq!(utc_timestamp(leap, true), "2000-02-29T00:00:00Z");
        assert_eq!(
            utc_timestamp(std::time::UNIX_EPOCH, true),
            "1970-01-01T00:00:00Z"
        );
    }

    #[test]
    fn numbers_round_trip() {
        for v in [0.1, 1.0 / 3.0, 3.6e5, 1e-300, -2.5e-7] {
            assert_eq!(num(v).parse::<f64>().ok(), Some(v));
        }
        assert_eq!(num(f64::INFINITY), "inf");
        assert_eq!(num(f64::NAN), "NaN");
    }
}
