//! The faults of the run's plan that an agent carries out itself (delay, drop, nan, panic),
//! all in one place: parsed from `--fault` (by `lbcs::fault`, the one fault syntax), due with the state of the step they name, acted
//! out on that state before it is published.

use std::time::Duration;

use lbcs::fault::{AgentFault, FaultAction};
use lbcs::model::SwarmPositions;

use crate::integration::Label;

/// What becomes of a state about to be published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    Publish,
    /// The publish is lost and this agent hangs as if it never completed: the world must
    /// notice the stall and have the state recomputed from shared memory.
    Drop,
}

/// The faults still to come, and the swarm that carries them out (named in the logs).
#[derive(Debug)]
pub struct Faults {
    pending: Vec<AgentFault>,
    swarm: String,
}

impl Faults {
    pub fn new(pending: Vec<AgentFault>, swarm: &str) -> Self {
        Faults {
            pending,
            swarm: swarm.to_owned(),
        }
    }

    /// Carries out on the start state (labelled `label`) the fault due with it. Every fault
    /// of the start state is logged, a drop too.
    pub fn on_start_state(&mut self, label: &Label, state: &mut SwarmPositions) -> Fate {
        let Some(f) = self.take(label) else {
            return Fate::Publish;
        };
        self.inject(f, state);
        match f.action {
            FaultAction::Drop => Fate::Drop,
            _ => Fate::Publish,
        }
    }

    /// Carries out on the state labelled `label`, computed by a round, the fault due with it
    /// (a drop is not logged: the agent just goes silent).
    pub fn on_state(&mut self, label: &Label, state: &mut SwarmPositions) -> Fate {
        let Some(f) = self.take(label) else {
            return Fate::Publish;
        };
        if f.action == FaultAction::Drop {
            return Fate::Drop;
        }
        self.inject(f, state);
        Fate::Publish
    }

    /// The fault due with the state `label`, if any: faults act on the published state of
    /// the step they name (its stage-0 sample), once.
    fn take(&mut self, label: &Label) -> Option<AgentFault> {
        if label.stage != 0 {
            return None;
        }
        let i = self.pending.iter().position(|f| f.step <= label.step)?;
        Some(self.pending.remove(i))
    }

    /// Carries out an agent's own fault on the state it is about to publish (`drop` is the
    /// caller's: it does not publish).
    fn inject(&self, f: AgentFault, state: &mut SwarmPositions) {
        tracing::warn!(
            "agent `{}`: fault `{}` at step {}",
            self.swarm,
            f.action.name(),
            f.step
        );
        match f.action {
            FaultAction::Nan => {
                if let Some(x) = state.xs.first_mut() {
                    *x = f64::NAN;
                }
            }
            FaultAction::Delay => std::thread::sleep(Duration::from_millis(f.duration_ms)),
            FaultAction::Panic => panic!("fault injection: panic at step {}", f.step),
            _ => {}
        }
    }
}
