//! The faults of the run's plan that an agent carries out itself (delay, drop, nan, lie,
//! corrupt, panic), all in one place: parsed from `--fault` (by `lbcs::fault`, the one fault
//! syntax), due with the state of the step they name, acted out on that state, or on how it
//! is published, before it is published.

use std::time::Duration;

use lbcs::fault::{AgentFault, FaultAction};
use lbcs::model::SwarmPositions;

use crate::integration::Label;

/// What becomes of a state about to be published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    Publish(Tamper),
    /// The publish is lost and this agent hangs as if it never completed: the world must
    /// notice the stall and have the state recomputed from shared memory.
    Drop,
}

/// What a `lie` or a `corrupt` fault does to a state's publication, not to the state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tamper {
    /// The header claims a wrong T and a wrong smallest Q for the positions it evaluated.
    pub lie: bool,
    /// The lowest bit of this individual's x is flipped in the sample only.
    pub flip_x: Option<usize>,
}

/// The faults still to come, and the swarm that carries them out (named in the logs).
#[derive(Debug)]
pub struct Faults {
    pending: Vec<AgentFault>,
    swarm: String,
    /// Where a step's evaluation travels: in the header of the step's own start state
    /// (dopri5, whose last stage evaluates the step's end) or of the state after it.
    evaluation_in_own_start: bool,
    /// A `lie` whose step's evaluation goes out with the next state published.
    lie_next: bool,
}

impl Faults {
    pub fn new(pending: Vec<AgentFault>, swarm: &str, evaluation_in_own_start: bool) -> Self {
        Faults {
            pending,
            swarm: swarm.to_owned(),
            evaluation_in_own_start,
            lie_next: false,
        }
    }

    /// Carries out on the start state (labelled `label`) the fault due with it. Every fault
    /// of the start state is logged, a drop too.
    pub fn on_start_state(&mut self, label: &Label, state: &mut SwarmPositions) -> Fate {
        self.on_published(label, state, true)
    }

    /// Carries out on the state labelled `label`, computed by a round, the fault due with it
    /// (a drop is not logged: the agent just goes silent).
    pub fn on_state(&mut self, label: &Label, state: &mut SwarmPositions) -> Fate {
        self.on_published(label, state, false)
    }

    fn on_published(&mut self, label: &Label, state: &mut SwarmPositions, log_drop: bool) -> Fate {
        let lie_now = std::mem::take(&mut self.lie_next);
        let Some(f) = self.take(label) else {
            return Fate::Publish(Tamper {
                lie: lie_now,
                flip_x: None,
            });
        };
        if f.action == FaultAction::Drop {
            if log_drop {
                self.inject(f, state);
            }
            return Fate::Drop;
        }
        Fate::Publish(self.act(f, lie_now, state))
    }

    /// Carries out fault `f` of the state about to be published (the state labelled with
    /// `f`'s step), and says how to publish it. `lie_now`: a lie armed by the state before.
    fn act(&mut self, f: AgentFault, lie_now: bool, state: &mut SwarmPositions) -> Tamper {
        self.inject(f, state);
        let mut tamper = Tamper {
            lie: lie_now,
            flip_x: None,
        };
        match f.action {
            // The evaluation of this step's positions goes out with this state only for
            // dopri5 past its first step; otherwise with the next one.
            FaultAction::Lie if self.evaluation_in_own_start && f.step > 0 => tamper.lie = true,
            FaultAction::Lie => self.lie_next = true,
            FaultAction::Corrupt if !state.is_empty() => {
                tamper.flip_x = Some(f.step as usize % state.len());
            }
            _ => {}
        }
        tamper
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
    /// caller's: it does not publish; `lie` and `corrupt` change only the publication).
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
