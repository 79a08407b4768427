//! Where the monitor starts logging: at the run's beginning, or — restarted after it was
//! lost — after the last whole step in the logs it keeps.

use std::path::Path;

use lbcs::error::Failure;
use lbcs::integrate::Integrator;
use lbcs::integrate::{self, AdaptiveClock};
use lbcs::rundir::{InputsLog, ResumePoint, RunLog};
use lbcs::scenario::Resolved;

/// The first step and round the monitor logs, and the dopri5 clock as it stands there.
pub struct Cursor {
    /// The first step to log (the steps before it are in the logs).
    pub first_step: u64,
    /// The label of the first round to read.
    pub first_round: u64,
    /// Rounds per step of the run's integrator (per trial step for dopri5).
    pub rounds_per_step: u64,
    /// dopri5 only: the step controller, replayed up to the trial in progress.
    pub adaptive: Option<AdaptiveClock>,
}

/// Opens the run directory `out` for the run `r` — a new one, or with `resume` the logs of a
/// lost monitor kept up to their last whole step — and finds where logging goes on.
pub fn open(
    out: &Path,
    r: &Resolved,
    resume: bool,
) -> Result<(RunLog, InputsLog, Cursor), Failure> {
    let names: Vec<String> = r.scenario.swarm.iter().map(|s| s.name.clone()).collect();
    let (log, resume_at) = if resume {
        RunLog::resume(out, r)?
    } else {
        (RunLog::create(out, r)?, ResumePoint::default())
    };
    // The inputs of the step before the first logged one come again with the states (the
    // agents keep more than a window of them), so its rows are written again.
    let inputs = match resume {
        true => InputsLog::resume(out, names, resume_at.first_step.saturating_sub(1))?,
        false => InputsLog::create(out, names)?,
    };
    Ok((log, inputs, Cursor::at(r, &resume_at)?))
}

impl Cursor {
    fn at(r: &Resolved, resume_at: &ResumePoint) -> Result<Cursor, Failure> {
        let method = r.scenario.time.integrator;
        let first_step = resume_at.first_step;
        let per = integrate::rounds_per_step(method);
        let mut adaptive = (method == Integrator::Dopri5).then(|| {
            let time = &r.scenario.time;
            AdaptiveClock::new(time.dt, time.t_end, time.rtol, time.atol)
        });
        let first_round = match adaptive.as_mut() {
            // The step controller replays the logged trials and begins the next one, whose end
            // is the label to read again.
            Some(clock) if first_step > 0 => {
                for row in &resume_at.trials {
                    clock.begin_trial().map_err(Failure::runtime)?;
                    clock.end_trial_norm(row.error);
                }
                clock.begin_trial().map_err(Failure::runtime)?;
                (clock.trials() + 1) * per
            }
            _ => first_step * per,
        };
        Ok(Cursor {
            first_step,
            first_round,
            rounds_per_step: per,
            adaptive,
        })
    }
}
