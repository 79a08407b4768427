//! `lbcs-world replay RUN_DIR`: re-executes a run in one process from its `scenario.toml` and
//! `inputs.csv` and checks that the logs come out byte for byte as the run wrote them.
//!
//! A lockstep run depends on no timing, so its replay is the reference. A `latest` run's
//! answer depends on which peer states each agent happened to compute with; `inputs.csv`
//! names them (step labels), and since every published state is a deterministic function of
//! its predecessor and of the peer states its step used, the replay recomputes every state
//! in an order that honours those dependencies — a peer's state may be from a later step
//! than the step that used it — and then logs every step's joint state as the monitor did.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::integrate::{self, FixedStepper};
use lbcs::model::SwarmPositions;
use lbcs::rundir::files::{
    CLEARANCE_CSV, INPUTS_CSV, LYAPUNOV_CSV, META_JSON, SCENARIO_TOML, SUMMARY_JSON, SWARMS_CSV,
    TRAJECTORY_CSV,
};
use lbcs::rundir::{InputRow, Meta, Outcome, RunEnd, RunLog, Summary, read_inputs, write_json};
use lbcs::scenario::{self, Coupling, Overrides, Resolved};

/// The logs a replay must reproduce byte for byte.
const REPLAYED_LOGS: [&str; 4] = [LYAPUNOV_CSV, SWARMS_CSV, TRAJECTORY_CSV, CLEARANCE_CSV];

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A run directory written by `lbcs-world run`.
    run_dir: PathBuf,
    /// Where to write the replay's run directory (default: RUN_DIR/replay).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn replay(args: &ReplayArgs) -> CommandResult {
    let scenario_path = args.run_dir.join(SCENARIO_TOML);
    if !scenario_path.is_file() {
        return Err(Failure::bad_input(format!(
            "error: `{}` holds no {SCENARIO_TOML}\n  fix: give a run directory written by `lbcs-world run`",
            args.run_dir.display()
        )));
    }
    let r = scenario::load(Some(&scenario_path), &Overrides::default())?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.run_dir.join("replay"));
    if same_dir(&out, &args.run_dir) {
        return Err(Failure::bad_input(format!(
            "error: flag `--out`: `{}` is the run directory itself; the replay would overwrite the logs it checks\n  fix: give another directory",
            out.display()
        )));
    }
    let started = Instant::now();
    let summary = match r.scenario.time.coupling {
        Coupling::Lockstep => crate::reference::run(&r, &out)?,
        Coupling::Latest => {
            let last_logged = last_logged_step(&args.run_dir.join(LYAPUNOV_CSV))?;
            let rows = read_inputs(&args.run_dir.join(INPUTS_CSV), &names(&r))?;
            replay_latest(&r, &rows, last_logged, &out, started)?
        }
    };
    compare(&args.run_dir, &out, &summary)
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

fn names(r: &Resolved) -> Vec<String> {
    r.scenario.swarm.iter().map(|s| s.name.clone()).collect()
}

/// The last step in the run's `lyapunov.csv` (the replay logs no further).
fn last_logged_step(path: &Path) -> Result<u64, Failure> {
    let text =
        std::fs::read_to_string(path).map_err(|e| lbcs::error::io_failure("read", path, e))?;
    let last = text
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse::<u64>().ok())
        .last();
    last.ok_or_else(|| {
        Failure::bad_input(format!(
            "error: `{}` has no logged step\n  fix: replay a run that logged at least its start",
            path.display()
        ))
    })
}

/// Compares the replay's logs with the run's: prints the verdict, exit 0 when all are the
/// same bytes, 1 (naming the first step that differs) when one is not.
fn compare(run_dir: &Path, out: &Path, summary: &Summary) -> CommandResult {
    let mut differ = Vec::new();
    for name in REPLAYED_LOGS {
        let ran = std::fs::read_to_string(run_dir.join(name))
            .map_err(|e| lbcs::error::io_failure("read", &run_dir.join(name), e))?;
        let replayed = std::fs::read_to_string(out.join(name))
            .map_err(|e| lbcs::error::io_failure("read", &out.join(name), e))?;
        if let Some((line, step)) = first_difference(&ran, &replayed) {
            differ.push(format!("{name} differs first at line {line} (step {step})"));
        }
    }
    let steps = summary.steps;
    if differ.is_empty() {
        lbcs::cli::print_stdout(&format!(
            "replay of {}: {} byte-identical over {steps} steps; replay in {}\n",
            run_dir.display(),
            REPLAYED_LOGS.join(", "),
            out.display()
        ));
        return Ok(exit::OK);
    }
    lbcs::cli::print_stdout(&format!(
        "replay of {} DIFFERS:\n  {}\n  replay in {}\n",
        run_dir.display(),
        differ.join("\n  "),
        out.display()
    ));
    Ok(exit::VERDICT_FAILED)
}

/// The first line (1-based) where two logs differ, with the step that line (of either) is.
fn first_difference(a: &str, b: &str) -> Option<(usize, String)> {
    let (mut la, mut lb) = (a.lines(), b.lines());
    for line in 1.. {
        match (la.next(), lb.next()) {
            (None, None) => return None,
            (x, y) if x == y => continue,
            (x, y) => {
                let step = x
                    .or(y)
                    .and_then(|l| l.split(',').next())
                    .unwrap_or("?")
                    .to_string();
                return Some((line, step));
            }
        }
    }
    None
}

/// Every swarm's states, step by step, as far as the recorded inputs reach.
struct Trajectories {
    states: Vec<Vec<SwarmPositions>>,
}

/// Each swarm's record: for step n, the step label of each peer's state it used.
type Record = Vec<Vec<Option<Vec<(usize, u64)>>>>;

fn record_of(r: &Resolved, rows: &[InputRow]) -> Result<Record, Failure> {
    let k = r.model.swarm_count();
    let steps = r.fixed_steps() as usize;
    let mut record: Record = vec![vec![None; steps]; k];
    for row in rows {
        let Some(slot) = record[row.swarm].get_mut(row.step as usize) else {
            return Err(Failure::bad_input(format!(
                "error: {INPUTS_CSV}: step {} of swarm {} is beyond the run's {steps} steps\n  fix: replay a run directory as `lbcs-world run` wrote it",
                row.step, row.swarm
            )));
        };
        let peers = slot.get_or_insert_with(Vec::new);
        // A restarted agent may have recorded a step again; only the last record counts,
        // and the monitor kept only one: keep the last row of each peer.
        match peers.iter_mut().find(|(p, _)| *p == row.peer) {
            Some(entry) => entry.1 = row.peer_step,
            None => peers.push((row.peer, row.peer_step)),
        }
    }
    Ok(record)
}

impl Trajectories {
    /// Recomputes every state up to step `last` that the record allows, each once its
    /// dependencies (its own previous state and the peer states its step used) are there.
    fn recompute(r: &Resolved, record: &Record, last: u64) -> Result<Self, Failure> {
        let method = r.scenario.time.integrator;
        let dt = r.scenario.time.dt;
        let mut steppers: Vec<FixedStepper> = r
            .start
            .iter()
            .map(|p| FixedStepper::new(method, dt, p))
            .collect();
        let mut t = Trajectories {
            states: r.start.iter().map(|p| vec![p.clone()]).collect(),
        };
        loop {
            let mut progressed = false;
            for (k, stepper) in steppers.iter_mut().enumerate() {
                while let Some(peers) = t.next_ready(k, record, last) {
                    let next = t.step(r, k, &peers, stepper);
                    t.states[k].push(next);
                    progressed = true;
                }
            }
            if !progressed {
                return Ok(t);
            }
        }
    }

    /// The peer states swarm k's next step uses, if the record has it and they are computed.
    fn next_ready(&self, k: usize, record: &Record, last: u64) -> Option<Vec<(usize, u64)>> {
        let n = self.states[k].len() - 1;
        if n as u64 >= last {
            return None;
        }
        // A swarm without peers records nothing: its steps depend on itself alone.
        let alone = Vec::new();
        let peers = match record[k].get(n) {
            Some(Some(peers)) => peers,
            _ if self.states.len() == 1 => &alone,
            _ => return None,
        };
        peers
            .iter()
            .all(|&(l, p)| (p as usize) < self.states[l].len())
            .then(|| peers.clone())
    }

    /// Swarm k's step from its latest state with the peers' states `peers` held over every
    /// stage, by the agents' arithmetic (`Model::eval_swarm`, the stepper).
    fn step(
        &self,
        r: &Resolved,
        k: usize,
        peers: &[(usize, u64)],
        stepper: &mut FixedStepper,
    ) -> SwarmPositions {
        let mut all: Vec<SwarmPositions> = r.start.clone();
        for &(l, p) in peers {
            all[l].clone_from(&self.states[l][p as usize]);
        }
        all[k].clone_from(self.states[k].last().expect("the start state"));
        let (mut grad, mut vel, mut next) = Default::default();
        for stage in 0..integrate::rounds_per_step(r.scenario.time.integrator) as u32 {
            let centres = r.model.centres(&all);
            r.model.eval_swarm(k, &all, &centres, &mut grad);
            r.model.gradient_to_velocity(k, &grad, &mut vel);
            stepper.advance(stage, &vel, &mut next);
            std::mem::swap(&mut all[k], &mut next);
        }
        std::mem::take(&mut all[k])
    }
}

/// Replays a `latest` run up to its last logged step `last` into the run directory `out`.
fn replay_latest(
    r: &Resolved,
    rows: &[InputRow],
    last: u64,
    out: &Path,
    started: Instant,
) -> Result<Summary, Failure> {
    let record = record_of(r, rows)?;
    let trajectories = Trajectories::recompute(r, &record, last)?;
    let mut log = RunLog::create(out, r)?;
    write_json(&out.join(META_JSON), &Meta::new("replay", "replay", r))?;
    let dt = r.scenario.time.dt;
    let mut outcome = Outcome::Finished;
    let mut logged = 0;
    for step in 0..=last {
        let Some(positions) = trajectories.joint(step) else {
            outcome = Outcome::Faulted;
            tracing::warn!(
                "{INPUTS_CSV} lets the replay reach step {} of every swarm, not step {last}",
                step.saturating_sub(1)
            );
            break;
        };
        let eval = r.model.evaluate(&positions);
        logged = step;
        if log
            .log_step(step, integrate::step_time(step, dt), &positions, &eval)?
            .abort
        {
            outcome = Outcome::Aborted;
            break;
        }
    }
    let end = RunEnd {
        outcome,
        reason: String::new(),
        mode: "replay".into(),
        integrator: r.scenario.time.integrator.name().into(),
        dt,
        rounds: logged * integrate::rounds_per_step(r.scenario.time.integrator),
        wall_s: started.elapsed().as_secs_f64(),
        accepted_steps: logged,
        rejected_steps: 0,
        restarts: 0,
        faults: 0,
    };
    let summary = log.finish(end)?;
    write_json(&out.join(SUMMARY_JSON), &summary)?;
    Ok(summary)
}

impl Trajectories {
    /// Every swarm's state of `step`, if all are computed.
    fn joint(&self, step: u64) -> Option<Vec<SwarmPositions>> {
        self.states
            .iter()
            .map(|s| s.get(step as usize).cloned())
            .collect()
    }
}
