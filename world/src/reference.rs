//! `lbcs-world reference`: the whole scenario in one process, no IPC. It drives one stepper
//! per swarm through the same rounds a distributed run takes, with the same model calls, so a
//! distributed run must equal it bit for bit.

use std::path::Path;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use lbcs::error::Failure;
use lbcs::integrate::Integrator;
use lbcs::integrate::{
    self, AdaptiveClock, Dopri5Stepper, FixedStepper, NextTrial, SwarmTrial, TrialEnd,
};
use lbcs::model::{Evaluation, SwarmPositions};
use lbcs::rundir::files::{META_JSON, SUMMARY_JSON};
use lbcs::rundir::{Meta, Outcome, RunEnd, RunLog, Summary, write_json};
use lbcs::scenario::Resolved;

/// Integrates `r`, writes the run directory `out` and returns the summary (also written).
pub fn run(r: &Resolved, out: &Path) -> Result<Summary, Failure> {
    let run_id = out
        .file_name()
        .map_or_else(|| "reference".into(), |n| n.to_string_lossy().into_owned());
    let mut log = RunLog::create(out, r)?;
    write_json(&out.join(META_JSON), &Meta::new(&run_id, "reference", r))?;
    let started = Instant::now();
    let progress = progress_bar(r.scenario.time.t_end);
    let result = match r.scenario.time.integrator {
        Integrator::Euler | Integrator::Rk4 => fixed(r, &mut log, &progress),
        Integrator::Dopri5 => adaptive(r, &mut log, &progress),
    };
    progress.finish_and_clear();
    let tally = result?;
    let end = RunEnd {
        outcome: tally.outcome,
        reason: tally.reason,
        mode: "reference".into(),
        integrator: r.scenario.time.integrator.name().into(),
        dt: r.scenario.time.dt,
        rounds: tally.rounds,
        wall_s: started.elapsed().as_secs_f64(),
        accepted_steps: tally.accepted,
        rejected_steps: tally.rejected,
        restarts: 0,
        faults: 0,
    };
    let summary = log.finish(end)?;
    write_json(&out.join(SUMMARY_JSON), &summary)?;
    Ok(summary)
}

struct Tally {
    outcome: Outcome,
    reason: String,
    rounds: u64,
    accepted: u64,
    rejected: u64,
}

fn progress_bar(t_end: f64) -> ProgressBar {
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} t {msg} [{bar:30}] {percent}% ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(format!("0 / {t_end}"));
    bar
}

fn tick(bar: &ProgressBar, t: f64, t_end: f64, l: f64) {
    bar.set_position((t / t_end * 1000.0) as u64);
    bar.set_message(format!("{t:.2} / {t_end}  L {l:.4e}"));
}

fn fixed(r: &Resolved, log: &mut RunLog, bar: &ProgressBar) -> Result<Tally, Failure> {
    let method = r.scenario.time.integrator;
    let dt = r.scenario.time.dt;
    let t_end = r.scenario.time.t_end;
    let steps = r.fixed_steps();
    let per = integrate::rounds_per_step(method);
    let mut steppers: Vec<FixedStepper> = r
        .start
        .iter()
        .map(|p| FixedStepper::new(method, dt, p))
        .collect();
    let mut positions = r.start.clone();
    let mut next: Vec<SwarmPositions> = positions.clone();
    let mut rounds = 0u64;
    let mut outcome = Outcome::Finished;
    // Steps completed so far: fewer than `steps` when a violation aborts the run.
    let mut done = 0u64;
    for round in 0.. {
        let at = integrate::fixed_round_pos(method, dt, round);
        let eval = r.model.evaluate(&positions);
        rounds += 1;
        if at.stage == 0 {
            done = at.step;
            let check = log.log_step(at.step, at.t, &positions, &eval)?;
            if at.step.is_multiple_of(64) {
                tick(bar, at.t, t_end, eval.lyapunov);
            }
            if check.abort {
                outcome = Outcome::Aborted;
                break;
            }
            if at.step == steps {
                break;
            }
        }
        advance_all(&mut steppers, at.stage, &eval, &mut next);
        std::mem::swap(&mut positions, &mut next);
        debug_assert_eq!(round + 1 == (at.step + 1) * per, at.stage as u64 + 1 == per);
    }
    Ok(Tally {
        outcome,
        reason: String::new(),
        rounds,
        accepted: done,
        rejected: 0,
    })
}

fn advance_all(
    steppers: &mut [FixedStepper],
    stage: u32,
    eval: &Evaluation,
    next: &mut [SwarmPositions],
) {
    for ((st, v), nx) in steppers
        .iter_mut()
        .zip(&eval.velocities)
        .zip(next.iter_mut())
    {
        st.advance(stage, v, nx);
    }
}

fn adaptive(r: &Resolved, log: &mut RunLog, bar: &ProgressBar) -> Result<Tally, Failure> {
    let time = &r.scenario.time;
    let t_end = time.t_end;
    let mut clock = AdaptiveClock::new(time.dt, t_end, time.rtol, time.atol);
    let mut steppers: Vec<Dopri5Stepper> = r.start.iter().map(Dopri5Stepper::new).collect();
    let mut stage_pos = r.start.clone();
    let mut next = r.start.clone();
    let tally = |clock: &AdaptiveClock, outcome, reason: String, rounds| Tally {
        outcome,
        reason,
        rounds,
        accepted: clock.accepted,
        rejected: clock.rejected,
    };

    // Stage 0 of the first step; afterwards k1 comes from the previous step's last stage.
    let eval0 = r.model.evaluate(&stage_pos);
    let mut rounds = 1u64;
    let first = log.log_step(0, 0.0, &stage_pos, &eval0)?;
    if first.abort {
        return Ok(tally(&clock, Outcome::Aborted, String::new(), rounds));
    }
    for (st, (v, nx)) in steppers
        .iter_mut()
        .zip(eval0.velocities.iter().zip(&mut next))
    {
        st.advance(0, v, 0.0, nx);
    }

    let mut trial = match clock.finished() {
        true => NextTrial::Finished,
        false => match clock.begin_trial() {
            Ok(h) => NextTrial::Begun(h),
            Err(why) => NextTrial::Underflow(why),
        },
    };
    loop {
        let h = match trial {
            NextTrial::Begun(h) => h,
            NextTrial::Finished => break,
            NextTrial::Underflow(why) => return Ok(tally(&clock, Outcome::Aborted, why, rounds)),
        };
        let stages = Stages {
            r,
            steppers: &mut steppers,
            stage_pos: &mut stage_pos,
            next: &mut next,
        };
        let (end_eval, swarm_trials) = stages.run(h);
        rounds += 6;
        let errors = steppers
            .iter()
            .zip(&swarm_trials)
            .map(|(st, trial)| trial.error(st, h, time.rtol, time.atol));
        let turn = clock.turn(errors);
        log.log_trial(&turn.row)?;
        if let TrialEnd::Accepted { step, t } = turn.end {
            for st in &mut steppers {
                st.accept();
            }
            let check = log.log_step(step, t, &stage_pos, &end_eval)?;
            if step.is_multiple_of(16) {
                tick(bar, t, t_end, end_eval.lyapunov);
            }
            if check.abort {
                return Ok(tally(&clock, Outcome::Aborted, String::new(), rounds));
            }
        }
        trial = turn.next;
    }
    Ok(tally(&clock, Outcome::Finished, String::new(), rounds))
}

/// The stages 1 to 6 of one dopri5 trial step, every swarm at once.
struct Stages<'a> {
    r: &'a Resolved,
    steppers: &'a mut [Dopri5Stepper],
    stage_pos: &'a mut Vec<SwarmPositions>,
    next: &'a mut Vec<SwarmPositions>,
}

impl Stages<'_> {
    /// Runs the trial of size `h`: the evaluation at its end (the accepted step's, if it is
    /// accepted; `stage_pos` then holds its positions) and every swarm's trial-end rule.
    fn run(mut self, h: f64) -> (Evaluation, Vec<SwarmTrial>) {
        for (st, sp) in self.steppers.iter().zip(self.stage_pos.iter_mut()) {
            st.first_stage_positions(h, sp);
        }
        let mut trials = vec![SwarmTrial::default(); self.steppers.len()];
        for stage in 1..6u32 {
            self.stage(stage, h, &mut trials);
            std::mem::swap(self.stage_pos, self.next);
        }
        let end = self.stage(6, h, &mut trials);
        (end, trials)
    }

    /// Evaluates the model at `stage_pos` and advances every swarm into `next`.
    fn stage(&mut self, stage: u32, h: f64, trials: &mut [SwarmTrial]) -> Evaluation {
        let eval = self.r.model.evaluate(self.stage_pos);
        for (trial, sw) in trials.iter_mut().zip(&eval.swarms) {
            trial.observe(sw);
        }
        for (st, (v, nx)) in self
            .steppers
            .iter_mut()
            .zip(eval.velocities.iter().zip(self.next.iter_mut()))
        {
            st.advance(stage, v, h, nx);
        }
        eval
    }
}
