//! [`RunLog`]: the CSV logs and events of a run, written step by step, and the summary they add
//! up to. The reference and the monitor both log through it, so their files agree byte for
//! byte when their inputs do.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use super::files::{
    CLEARANCE_CSV, CLEARANCE_HEADER, EVENTS_JSONL, LYAPUNOV_CSV, LYAPUNOV_HEADER, SCENARIO_TOML,
    SWARMS_CSV, SWARMS_HEADER, TRAJECTORY_CSV, TRAJECTORY_HEADER, TRIALS_CSV, TRIALS_HEADER,
};
use super::summary::{Clearances, Closest, Outcome, RunEnd, Summary, Verdict};
use crate::error::{Failure, io_failure};
use crate::integrate::{Integrator, TrialRow};
use crate::model::{Evaluation, Model, SwarmPositions};
use crate::scenario::{OnViolation, Resolved};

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

/// A claim of an agent about its swarm at a step that the monitor's own evaluation of the
/// published positions contradicts: a violation of `"set": "mismatch"`.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// The swarm whose agent made the claim.
    pub swarm: usize,
    /// What was claimed: `T`, `S`, `min_q` … `gap_o`, `velocity`, or `positions` (a sample
    /// that differs from its agent's state: its digest).
    pub quantity: &'static str,
    pub claimed: Value,
    pub found: Value,
}

/// A number for a JSON event: finite numbers as numbers, the others as `num`'s strings.
pub fn json_number(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        json!(num(v))
    }
}

/// A JSON value in a message: strings without their quotes.
fn shown(v: &Value) -> String {
    v.as_str().map_or_else(|| v.to_string(), str::to_owned)
}

/// Writes the logs of one run, step by step, and keeps what the summary needs.
#[derive(Debug)]
pub struct RunLog {
    dir: PathBuf,
    pub(super) model: Model,
    pub(super) names: Vec<String>,
    trajectory_every: u64,
    tolerance: f64,
    on_violation: OnViolation,
    lyapunov: csv::Writer<BufWriter<File>>,
    swarms: csv::Writer<BufWriter<File>>,
    trajectory: csv::Writer<BufWriter<File>>,
    clearance: csv::Writer<BufWriter<File>>,
    trials: Option<csv::Writer<BufWriter<File>>>,
    pub(super) events: BufWriter<File>,
    last: Option<LastStep>,
    pub(super) stats: Stats,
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
pub(super) struct Stats {
    pub(super) steps_logged: u64,
    pub(super) l_initial: f64,
    pub(super) l_prev: f64,
    pub(super) l_final: f64,
    pub(super) max_rel_increase: f64,
    pub(super) min_q: f64,
    pub(super) min_w: f64,
    pub(super) min_o: f64,
    pub(super) violations: u64,
    pub(super) first_violation: Option<String>,
    pub(super) distances: Vec<f64>,
    pub(super) arrived: Vec<bool>,
    pub(super) arrival_t: Vec<Option<f64>>,
    pub(super) clearance: Clearances,
}

/// Formats f64 so it reads back to the same value (shortest round trip).
pub fn num(v: f64) -> String {
    num_in(&mut ryu::Buffer::new(), v).to_string()
}

/// [`num`] into `buffer`, allocating nothing.
pub fn num_in(buffer: &mut ryu::Buffer, v: f64) -> &str {
    if v.is_finite() {
        buffer.format_finite(v)
    } else if v.is_nan() {
        "NaN"
    } else if v > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

/// Writes one field of a row unless an earlier field of it failed.
fn put(log: &mut CsvLog, failed: &mut Option<csv::Error>, field: &str) {
    if failed.is_none() {
        *failed = log.write_field(field).err();
    }
}

/// One row of a CSV log, written field by field with its numbers formatted on the stack: the
/// monitor logs every step, and a `String` for every number was most of its allocations.
struct Row<'w> {
    log: &'w mut CsvLog,
    file: &'static str,
    digits: ryu::Buffer,
    integer: itoa::Buffer,
    failed: Option<csv::Error>,
}

impl<'w> Row<'w> {
    fn of(log: &'w mut CsvLog, file: &'static str) -> Self {
        Row {
            log,
            file,
            digits: ryu::Buffer::new(),
            integer: itoa::Buffer::new(),
            failed: None,
        }
    }

    fn text(mut self, field: &str) -> Self {
        put(self.log, &mut self.failed, field);
        self
    }

    fn num(mut self, v: f64) -> Self {
        put(self.log, &mut self.failed, num_in(&mut self.digits, v));
        self
    }

    fn int(mut self, v: u64) -> Self {
        put(self.log, &mut self.failed, self.integer.format(v));
        self
    }

    /// Ends the record (the first failure of any field is the row's).
    fn end(self) -> Result<(), Failure> {
        let ended = match self.failed {
            Some(e) => Err(e),
            None => self.log.write_record(None::<&[u8]>),
        };
        ended.map_err(|e| csv_err(self.file, e))
    }
}

pub(super) type CsvLog = csv::Writer<BufWriter<File>>;
/// Opens one CSV log of a run directory (created with its header, or reopened to append).
pub(super) type OpenLog<'a> = dyn Fn(&Path, &[&str]) -> Result<CsvLog, Failure> + 'a;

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

    pub(super) fn create_in(
        dir: &Path,
        resolved: &Resolved,
        open: &OpenLog,
    ) -> Result<Self, Failure> {
        std::fs::create_dir_all(dir).map_err(|e| io_failure("create directory", dir, e))?;
        let scenario_path = dir.join(SCENARIO_TOML);
        std::fs::write(&scenario_path, resolved.to_toml())
            .map_err(|e| io_failure("write", &scenario_path, e))?;
        let events_path = dir.join(EVENTS_JSONL);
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
            lyapunov: open(&dir.join(LYAPUNOV_CSV), &LYAPUNOV_HEADER)?,
            swarms: open(&dir.join(SWARMS_CSV), &SWARMS_HEADER)?,
            trajectory: open(&dir.join(TRAJECTORY_CSV), &TRAJECTORY_HEADER)?,
            clearance: open(&dir.join(CLEARANCE_CSV), &CLEARANCE_HEADER)?,
            trials: match resolved.scenario.time.integrator {
                Integrator::Dopri5 => Some(open(&dir.join(TRIALS_CSV), &TRIALS_HEADER)?),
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
        Row::of(&mut self.lyapunov, LYAPUNOV_CSV)
            .int(step)
            .num(t)
            .num(eval.lyapunov)
            .num(eval.min_q)
            .num(eval.min_w)
            .num(eval.min_o)
            .num(eval.max_speed())
            .end()?;
        self.log_swarms(step, t, eval)?;
        Row::of(&mut self.clearance, CLEARANCE_CSV)
            .int(step)
            .num(t)
            .num(eval.gap_q)
            .num(eval.gap_w)
            .num(eval.gap_o)
            .end()?;
        let c = &mut self.stats.clearance;
        Closest::update(&mut c.within_swarm, eval.gap_q, step, t);
        Closest::update(&mut c.between_swarms, eval.gap_w, step, t);
        Closest::update(&mut c.obstacle, eval.gap_o, step, t);
        let write_traj = step.is_multiple_of(self.trajectory_every);
        if write_traj {
            self.write_trajectory(step, t, positions, &eval.velocities)?;
        }
        self.remember_last(step, t, positions, &eval.velocities, write_traj);
        self.check_step(step, t, positions, eval)
    }

    /// One row per swarm in `swarms.csv`; keeps each swarm's distance and arrival.
    fn log_swarms(&mut self, step: u64, t: f64, eval: &Evaluation) -> Result<(), Failure> {
        for (k, sw) in eval.swarms.iter().enumerate() {
            let dist = (sw.centroid - self.model.swarms[k].target).norm();
            Row::of(&mut self.swarms, SWARMS_CSV)
                .int(step)
                .num(t)
                .text(&self.names[k])
                .num(sw.centroid.x)
                .num(sw.centroid.y)
                .num(dist)
                .num(sw.t)
                .end()?;
            let arrived = self.model.arrived(k, sw.centroid);
            self.stats.distances[k] = dist;
            self.stats.arrived[k] = arrived;
            if arrived && self.stats.arrival_t[k].is_none() {
                self.stats.arrival_t[k] = Some(t);
            }
        }
        Ok(())
    }

    /// Keeps the last step logged (reusing its buffers), for the trajectory written at the end.
    fn remember_last(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        velocities: &[SwarmPositions],
        write_traj: bool,
    ) {
        match &mut self.last {
            Some(last) => {
                last.step = step;
                last.t = t;
                for (dst, src) in last.positions.iter_mut().zip(positions) {
                    dst.clone_from(src);
                }
                for (dst, src) in last.velocities.iter_mut().zip(velocities) {
                    dst.clone_from(src);
                }
                last.trajectory_written = write_traj;
            }
            None => {
                self.last = Some(LastStep {
                    step,
                    t,
                    positions: positions.to_vec(),
                    velocities: velocities.to_vec(),
                    trajectory_written: write_traj,
                })
            }
        }
    }

    fn write_trajectory(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        velocities: &[SwarmPositions],
    ) -> Result<(), Failure> {
        for (k, (pos, vel)) in positions.iter().zip(velocities).enumerate() {
            for i in 0..pos.len() {
                Row::of(&mut self.trajectory, TRAJECTORY_CSV)
                    .int(step)
                    .num(t)
                    .text(&self.names[k])
                    .int(i as u64)
                    .num(pos.xs[i])
                    .num(pos.ys[i])
                    .num(vel.xs[i])
                    .num(vel.ys[i])
                    .end()?;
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

    /// Records the claims of the agents that the monitor found wrong at `step`.
    pub fn log_mismatches(
        &mut self,
        step: u64,
        t: f64,
        mismatches: &[Mismatch],
    ) -> Result<StepCheck, Failure> {
        for m in mismatches {
            let swarm = &self.names[m.swarm];
            let message = if m.quantity == "positions" {
                format!(
                    "the positions swarm `{swarm}` published at step {step} are not its agent's \
                     state (digest {} published, {} held): the sample changed on its way",
                    shown(&m.found),
                    shown(&m.claimed)
                )
            } else {
                format!(
                    "agent `{swarm}` claimed {} = {} at step {step}; the published positions \
                     give {}",
                    m.quantity, m.claimed, m.found
                )
            };
            let ev = json!({
                "kind": "violation", "set": "mismatch", "step": step, "t": t,
                "swarm": swarm, "agent": format!("agent:{swarm}"), "quantity": m.quantity,
                "claimed": m.claimed, "found": m.found, "message": message,
            });
            self.record_violation(ev)?;
        }
        let violation = !mismatches.is_empty();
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
        Row::of(w, TRIALS_CSV)
            .int(row.trial)
            .num(row.t)
            .num(row.dt)
            .num(row.error)
            .int(u64::from(row.accepted))
            .int(row.step)
            .end()
    }

    pub fn event(&mut self, ev: &Value) -> Result<(), Failure> {
        writeln!(self.events, "{ev}")
            .map_err(|e| io_failure("write", &self.dir.join(EVENTS_JSONL), e))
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
        let (verdict, reason) = self.verdict(&end);
        let s = &self.stats;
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
            final_centroid_distance: self.by_swarm(&s.distances),
            arrived: self.by_swarm(&s.arrived),
            arrival_t: self.by_swarm(&s.arrival_t),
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
            monitor_cpu_s: None,
            deadline_misses: None,
            wall_from_go_s: None,
        })
    }

    /// The verdict of the run and why: the driver's outcome, else the logs' findings.
    fn verdict(&self, end: &RunEnd) -> (Verdict, String) {
        let s = &self.stats;
        let not_arrived: Vec<&str> = self
            .names
            .iter()
            .zip(&s.arrived)
            .filter(|(_, a)| !**a)
            .map(|(n, _)| n.as_str())
            .collect();
        match end.outcome {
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
        }
    }

    /// One value per swarm as a JSON object keyed by the swarms' names.
    fn by_swarm<T: serde::Serialize>(&self, values: &[T]) -> serde_json::Map<String, Value> {
        self.names
            .iter()
            .zip(values)
            .map(|(n, v)| (n.clone(), json!(v)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_round_trip() {
        for v in [0.1, 1.0 / 3.0, 3.6e5, 1e-300, -2.5e-7] {
            assert_eq!(num(v).parse::<f64>().ok(), Some(v));
        }
        assert_eq!(num(f64::INFINITY), "inf");
        assert_eq!(num(f64::NAN), "NaN");
    }
}
