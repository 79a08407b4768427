//! Resuming a run directory whose monitor was lost: the logs cut back to the last step they
//! all hold, and what the summary needs rebuilt from the kept rows.

use std::io::BufWriter;
use std::path::Path;

use serde_json::Value;

use super::files::{
    CLEARANCE_CSV, EVENTS_JSONL, LYAPUNOV_CSV, SWARMS_CSV, TRAJECTORY_CSV, TRIALS_CSV,
};
use super::log::RunLog;
use super::summary::Closest;
use crate::error::{Failure, io_failure};
use crate::integrate::{Integrator, TrialRow};
use crate::scenario::Resolved;

/// Where a restarted monitor goes on (see [`RunLog::resume`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResumePoint {
    /// Steps below this one are logged; the monitor logs from here on.
    pub first_step: u64,
    /// dopri5: the trials logged so far, to replay the step controller; the monitor goes on
    /// with the trial after them.
    pub trials: Vec<TrialRow>,
}

impl RunLog {
    /// Reopens the logs of a run whose monitor was lost, for its successor: keeps every step
    /// before the last one that all logs hold completely, cuts everything after it (a
    /// partial line of a killed writer included), and rebuilds what the summary needs from
    /// the kept rows. Returns the log and where to go on ([`ResumePoint::first_step`] 0:
    /// start afresh). A dopri5 log goes back to the last trial whose steps are all logged;
    /// the trials before it replay the step controller.
    pub fn resume(dir: &Path, resolved: &Resolved) -> Result<(Self, ResumePoint), Failure> {
        let logs = KeptLogs::read(dir, resolved)?;
        let Some((redo, kept_trials)) = logs.redo_point(dir)? else {
            return Ok((Self::create(dir, resolved)?, ResumePoint::default()));
        };
        let keep = |step: u64| step < redo;
        let kept_trial_count = kept_trials.len() as u64;
        // Read before the logs are reopened: that recreates `events.jsonl`.
        let events_text = std::fs::read_to_string(dir.join(EVENTS_JSONL)).unwrap_or_default();
        let mut log = Self::create_appending(dir, resolved, |name| match name {
            LYAPUNOV_CSV => logs.lyapunov.cut(keep),
            SWARMS_CSV => logs.swarms.cut(keep),
            CLEARANCE_CSV => logs.clearance.cut(keep),
            TRIALS_CSV => logs
                .trials
                .as_ref()
                .map_or(0, |t| t.cut(|trial| trial < kept_trial_count)),
            _ => logs.trajectory.cut(keep),
        })?;
        log.keep_events(dir, &events_text, keep)?;
        // What check_step and log_step would have gathered over the kept steps.
        log.replay_lyapunov(&logs.lyapunov, redo);
        log.replay_swarms(&logs.swarms, redo);
        log.replay_clearance(&logs.clearance, redo);
        Ok((
            log,
            ResumePoint {
                first_step: redo,
                trials: kept_trials,
            },
        ))
    }

    /// Writes the events of the kept steps (`events_text`: the file as it was) back to
    /// `events.jsonl`, counts their violations, and reopens the file to append.
    fn keep_events(
        &mut self,
        dir: &Path,
        events_text: &str,
        keep: impl Fn(u64) -> bool,
    ) -> Result<(), Failure> {
        let events_path = dir.join(EVENTS_JSONL);
        let mut kept_events = String::new();
        for line in events_text
            .split_inclusive('\n')
            .filter(|l| l.ends_with('\n'))
        {
            let Ok(ev) = serde_json::from_str::<Value>(line) else {
                continue;
            };
            if ev["step"].as_u64().is_some_and(&keep) {
                kept_events.push_str(line);
                if ev["kind"] == "violation" {
                    self.stats.violations += 1;
                    if self.stats.first_violation.is_none() {
                        let msg = ev["message"].as_str().unwrap_or("violation");
                        self.stats.first_violation =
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
        self.events = BufWriter::new(events);
        Ok(())
    }

    /// L and the collision-set minima of the steps below `redo`.
    fn replay_lyapunov(&mut self, lyapunov: &LogFile, redo: u64) {
        for (_, fields) in lyapunov.rows().filter(|r| r.0 < redo) {
            let (l, q, w, o) = (
                field(&fields, 2),
                field(&fields, 3),
                field(&fields, 4),
                field(&fields, 5),
            );
            let st = &mut self.stats;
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
    }

    /// Each swarm's distance to its target and arrival over the steps below `redo`.
    fn replay_swarms(&mut self, swarms: &LogFile, redo: u64) {
        for (_, fields) in swarms.rows().filter(|r| r.0 < redo) {
            let Some(sw) = self
                .names
                .iter()
                .position(|name| fields.get(2) == Some(&name.as_str()))
            else {
                continue;
            };
            let t = field(&fields, 1);
            let centroid = nalgebra::Vector2::new(field(&fields, 3), field(&fields, 4));
            let arrived = self.model.arrived(sw, centroid);
            self.stats.distances[sw] = field(&fields, 5);
            self.stats.arrived[sw] = arrived;
            if arrived && self.stats.arrival_t[sw].is_none() {
                self.stats.arrival_t[sw] = Some(t);
            }
        }
    }

    /// The closest approaches over the steps below `redo`.
    fn replay_clearance(&mut self, clearance: &LogFile, redo: u64) {
        for (step, fields) in clearance.rows().filter(|r| r.0 < redo) {
            let t = field(&fields, 1);
            let c = &mut self.stats.clearance;
            Closest::update(&mut c.within_swarm, field(&fields, 2), step, t);
            Closest::update(&mut c.between_swarms, field(&fields, 3), step, t);
            Closest::update(&mut c.obstacle, field(&fields, 4), step, t);
        }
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
                .open(dir.join(EVENTS_JSONL))
                .map_err(|e| io_failure("open", &dir.join(EVENTS_JSONL), e))?,
        );
        Ok(log)
    }
}

/// The logs of a run directory as a lost monitor left them.
struct KeptLogs {
    lyapunov: LogFile,
    swarms: LogFile,
    clearance: LogFile,
    trajectory: LogFile,
    /// dopri5 runs only.
    trials: Option<LogFile>,
    swarm_count: usize,
}

impl KeptLogs {
    fn read(dir: &Path, resolved: &Resolved) -> Result<Self, Failure> {
        Ok(KeptLogs {
            lyapunov: LogFile::read(&dir.join(LYAPUNOV_CSV))?,
            swarms: LogFile::read(&dir.join(SWARMS_CSV))?,
            clearance: LogFile::read(&dir.join(CLEARANCE_CSV))?,
            trajectory: LogFile::read(&dir.join(TRAJECTORY_CSV))?,
            trials: match resolved.scenario.time.integrator {
                Integrator::Dopri5 => Some(LogFile::read(&dir.join(TRIALS_CSV))?),
                _ => None,
            },
            swarm_count: resolved.model.swarm_count(),
        })
    }

    /// The first step to log again and the trials kept before it; `None`: start afresh.
    fn redo_point(&self, dir: &Path) -> Result<Option<(u64, Vec<TrialRow>)>, Failure> {
        // The last step that every per-step log has whole; it is logged again, so that the
        // successor holds its positions (and writes its trajectory rows) itself.
        let complete = [
            self.lyapunov.last_complete_step(1),
            self.swarms.last_complete_step(self.swarm_count),
            self.clearance.last_complete_step(1),
        ]
        .into_iter()
        .min()
        .flatten();
        let Some(log) = &self.trials else {
            return Ok(complete.map(|step| (step, Vec::new())));
        };
        let rows = trial_rows(log, &dir.join(TRIALS_CSV))?;
        // The last trial whose steps are all in the step logs is judged again: an
        // accepted one logs its step again, a rejected one logs nothing.
        Ok(complete
            .and_then(|s| rows.iter().rposition(|row| row.step <= s))
            .map(|i| {
                let row = rows[i];
                let first = if row.accepted { row.step } else { row.step + 1 };
                (first, rows[..i].to_vec())
            }))
    }
}

/// Field `i` of a logged row as a number (NaN if it is missing or not one).
fn field(row: &[&str], i: usize) -> f64 {
    row.get(i)
        .map_or(f64::NAN, |v| v.parse().unwrap_or(f64::NAN))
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
