//! `--trace`: the monitor's track of the run's timeline (see `lbcs::trace`). Each turn of
//! the monitor's loop is a `turn` span, split into `log` (the steps it logged, when it
//! logged any) and `wait` (for the next wake-up); L and the logged round are counters. The
//! turns are kept as timestamps while the run goes and rendered only when the monitor stops.

use std::path::Path;

use lbcs::error::Failure;
use lbcs::protocol::Progress;
use lbcs::trace::{Track, now_ns};

/// One turn of the loop: when it began, when its logging ended and its wait began (with
/// what it logged, if anything), when the wait ended.
struct Turn {
    began: u64,
    logged_at: u64,
    logged: Option<Logged>,
    waited: u64,
}

/// What a turn logged up to: the step, its L and the next round to log.
struct Logged {
    step: u64,
    lyapunov: f64,
    next_round: u64,
}

/// The monitor's turns while it follows the run; keeps nothing for an untraced run (its
/// `turns` stay empty, so `logged` and `waited` find no turn to mark).
pub struct Timeline {
    traced: bool,
    turns: Vec<Turn>,
}

impl Timeline {
    pub fn new(traced: bool) -> Self {
        Timeline {
            traced,
            turns: Vec::new(),
        }
    }

    /// A turn of the loop begins.
    pub fn turn(&mut self) {
        if self.traced {
            let now = now_ns();
            self.turns.push(Turn {
                began: now,
                logged_at: now,
                logged: None,
                waited: now,
            });
        }
    }

    /// The turn logged up to `progress` (when `logged`); the wait begins.
    pub fn logged(&mut self, logged: bool, progress: &Progress) {
        if let Some(turn) = self.turns.last_mut() {
            turn.logged_at = now_ns();
            turn.logged = logged.then_some(Logged {
                step: progress.step,
                lyapunov: progress.lyapunov,
                next_round: progress.next_round,
            });
        }
    }

    /// The wait is over: the turn ends.
    pub fn waited(&mut self) {
        if let Some(turn) = self.turns.last_mut() {
            turn.waited = now_ns();
        }
    }

    /// Writes the track into the parts directory `dir` (nothing for an untraced run).
    pub fn write(&self, dir: &Path) -> Result<(), Failure> {
        if !self.traced {
            return Ok(());
        }
        let mut track = Track::new("monitor", 1);
        for turn in &self.turns {
            let waited = turn.waited.max(turn.logged_at);
            track.span("turn", turn.began, waited, None);
            if let Some(l) = &turn.logged {
                track.span("log", turn.began, turn.logged_at, Some(("step", l.step)));
                track.counter("L", turn.logged_at, l.lyapunov);
                track.counter("logged round", turn.logged_at, l.next_round as f64);
            }
            if waited > turn.logged_at {
                track.span("wait", turn.logged_at, waited, None);
            }
        }
        track.write_part(dir, "monitor")?;
        Ok(())
    }
}
