//! The monitor's log of the run: every completed step into the run directory, and the
//! progress the world follows (how far it has logged, L, the gap, violations, and whether the
//! run must stop).

use lbcs::error::Failure;
use lbcs::integrate::TrialTurn;
use lbcs::model::SwarmPositions;
use lbcs::protocol::{LAYOUT_HASH, PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Progress};
use lbcs::rundir::RunLog;

use crate::resume::Cursor;
use crate::verify::{Published, Verified, Verifier};

pub struct Logger<'a> {
    verifier: Verifier<'a>,
    log: RunLog,
    /// What the monitor has logged so far, as the world reads it.
    pub progress: Progress,
}

impl<'a> Logger<'a> {
    /// A logger that goes on at `cursor`, ready to tell the world so; it judges every step
    /// with `verifier`.
    pub fn new(verifier: Verifier<'a>, log: RunLog, cursor: &Cursor) -> Self {
        let progress = Progress {
            layout_hash: LAYOUT_HASH,
            next_round: cursor.first_round,
            step: cursor.first_step.saturating_sub(1),
            t: 0.0,
            lyapunov: f64::NAN,
            gap: f64::NAN,
            violations: 0,
            flags: PROGRESS_READY,
            pid: std::process::id(),
        };
        Logger {
            verifier,
            log,
            progress,
        }
    }

    /// A logger that believes what the agents say (benchmarks only: see
    /// [`Verifier::trusting`]).
    pub fn trusting_agents(mut self) -> Self {
        self.verifier = self.verifier.trusting();
        self
    }

    /// Whether the run is to stop: aborted, or finished.
    pub fn is_done(&self) -> bool {
        self.progress.flags & (PROGRESS_ABORT | PROGRESS_FINISHED) != 0
    }

    /// Logs the step from what the agents published about it, as the monitor's
    /// [`Verifier`] judges it (`last`: the run ends there); true when a violation of the
    /// step aborts the run.
    pub fn log_published(
        &mut self,
        step: u64,
        t: f64,
        published: &Published,
        last: bool,
    ) -> Result<bool, Failure> {
        let verified = self.verifier.verify(step, published, last);
        let aborted = self.log_step(step, t, published.positions, &verified);
        self.verifier.recycle(verified);
        aborted
    }

    /// Logs a step no agent evaluates (the run ends there) from the one full evaluation of
    /// the model in the monitor; true when the step's violation aborts the run.
    pub fn log_evaluated(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        digests: &[u64],
    ) -> Result<bool, Failure> {
        let verified = self.verifier.evaluate(positions, digests);
        self.log_step(step, t, positions, &verified)
    }

    /// Logs one step and records it in the progress the world follows; true when the step's
    /// violation aborts the run.
    fn log_step(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        verified: &Verified,
    ) -> Result<bool, Failure> {
        let eval = &verified.eval;
        let logged = self.log.log_step(step, t, positions, eval)?;
        let judged = self.log.log_mismatches(step, t, &verified.mismatches)?;
        let progress = &mut self.progress;
        progress.step = step;
        progress.t = t;
        progress.lyapunov = eval.lyapunov;
        progress.gap = eval.gap_q.min(eval.gap_w).min(eval.gap_o);
        progress.violations += u64::from(logged.violation || judged.violation);
        if logged.abort || judged.abort {
            progress.flags |= PROGRESS_ABORT;
            // A violation outranks whatever the step controller said next.
            progress.flags &= !PROGRESS_FINISHED;
        }
        Ok(logged.abort || judged.abort)
    }

    /// Logs the dopri5 trial step that `turn` ended (accepted or rejected).
    pub fn log_trial(&mut self, turn: &TrialTurn) -> Result<(), Failure> {
        self.log.log_trial(&turn.row)
    }

    pub fn flush(&mut self) -> Result<(), Failure> {
        self.log.flush()
    }

    /// The run directory's log, to record an event or finish it.
    pub fn log(&mut self) -> &mut RunLog {
        &mut self.log
    }

    pub fn into_parts(self) -> (RunLog, Progress) {
        (self.log, self.progress)
    }
}
