//! The monitor's log of the run: every completed step into the run directory, and the
//! progress the world follows (how far it has logged, L, the gap, violations, and whether the
//! run must stop).

use lbcs::error::Failure;
use lbcs::integrate::TrialTurn;
use lbcs::model::{Evaluation, Model, SwarmEval, SwarmPositions, lyapunov_from_parts};
use lbcs::protocol::{
    LAYOUT_HASH, PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Progress, StateHeader,
};
use lbcs::rundir::RunLog;

use crate::resume::Cursor;

pub struct Logger<'a> {
    model: &'a Model,
    log: RunLog,
    /// What the monitor has logged so far, as the world reads it.
    pub progress: Progress,
}

impl<'a> Logger<'a> {
    /// A logger that goes on at `cursor`, ready to tell the world so.
    pub fn new(model: &'a Model, log: RunLog, cursor: &Cursor) -> Self {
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
            model,
            log,
            progress,
        }
    }

    /// Whether the run is to stop: aborted, or finished.
    pub fn is_done(&self) -> bool {
        self.progress.flags & (PROGRESS_ABORT | PROGRESS_FINISHED) != 0
    }

    /// Logs the step at `positions` from what the agents published about it (see
    /// [`from_headers`]); true when the step's violation aborts the run.
    pub fn log_published(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        headers: &[StateHeader],
        velocities: &[SwarmPositions],
    ) -> Result<bool, Failure> {
        let eval = from_headers(self.model, positions, headers, velocities);
        self.log_step(step, t, positions, &eval)
    }

    /// Logs a step no agent evaluates (the run ends there) from the one full evaluation of
    /// the model in the monitor; true when the step's violation aborts the run.
    pub fn log_evaluated(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
    ) -> Result<bool, Failure> {
        let eval = self.model.evaluate(positions);
        self.log_step(step, t, positions, &eval)
    }

    /// Logs one step and records it in the progress the world follows; true when the step's
    /// violation aborts the run.
    fn log_step(
        &mut self,
        step: u64,
        t: f64,
        positions: &[SwarmPositions],
        eval: &Evaluation,
    ) -> Result<bool, Failure> {
        let check = self.log.log_step(step, t, positions, eval)?;
        let progress = &mut self.progress;
        progress.step = step;
        progress.t = t;
        progress.lyapunov = eval.lyapunov;
        progress.gap = eval.gap_q.min(eval.gap_w).min(eval.gap_o);
        if check.violation {
            progress.violations += 1;
        }
        if check.abort {
            progress.flags |= PROGRESS_ABORT;
            // A violation outranks whatever the step controller said next.
            progress.flags &= !PROGRESS_FINISHED;
        }
        Ok(check.abort)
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

/// The evaluation at `positions` from what the agents published about it: every swarm's
/// T, S and collision-set minima in the headers, its velocities in the payload. O(N), and the
/// same bits as [`lbcs::model::Model::evaluate`]: the same `SwarmEval`s, folded in the same
/// order (L by `lyapunov_from_parts`). Gradients are not logged, so they are left empty.
fn from_headers(
    model: &Model,
    positions: &[SwarmPositions],
    headers: &[StateHeader],
    velocities: &[SwarmPositions],
) -> Evaluation {
    let swarms: Vec<SwarmEval> = headers
        .iter()
        .enumerate()
        .map(|(k, h)| h.previous_eval(model.centre(k, &positions[k]).centroid))
        .collect();
    let fold = |f: fn(&SwarmEval) -> f64| swarms.iter().map(f).fold(f64::INFINITY, f64::min);
    Evaluation {
        lyapunov: lyapunov_from_parts(&model.swarms, &swarms),
        min_q: fold(|s| s.min_q),
        min_w: fold(|s| s.min_w),
        min_o: fold(|s| s.min_o),
        gap_q: fold(|s| s.gap_q),
        gap_w: fold(|s| s.gap_w),
        gap_o: fold(|s| s.gap_o),
        swarms,
        gradients: Vec::new(),
        velocities: velocities.to_vec(),
    }
}
