//! Fault plans (DESIGN §7): the `[[fault]]` entries and `--fault` flags of a run, carried out
//! at their step. Signals (`kill`, `term`, `stop`) are sent by the world when the monitor has
//! logged the step; the faults that need the agent's cooperation (`delay`, `drop`, `nan`,
//! `lie`, `corrupt`, `panic`) are handed to the agent on its command line (a hidden flag only the world
//! passes), so they cannot happen in a run nobody asked them for.

use std::time::{Duration, Instant};

use lbcs::error::Failure;
use lbcs::fault::{AgentFault, FaultAction, FaultSpec, FaultTarget};
use lbcs::scenario::Resolved;

use crate::children::{Children, Role};
use crate::events::{EventLog, WorldEvent};

/// Faults an agent carries out itself.
pub fn in_agent(action: FaultAction) -> bool {
    matches!(
        action,
        FaultAction::Delay
            | FaultAction::Drop
            | FaultAction::Nan
            | FaultAction::Lie
            | FaultAction::Corrupt
            | FaultAction::Panic
    )
}

/// The `--fault` values of each swarm's agent: the faults it carries out itself.
pub fn agent_flags(r: &Resolved) -> Vec<Vec<String>> {
    let mut flags = vec![Vec::new(); r.model.swarm_count()];
    for f in &r.scenario.fault {
        if let (Some(FaultTarget::Agent(k)), true) = (r.fault_target(f), in_agent(f.action)) {
            flags[k].push(AgentFault::flag(f));
        }
    }
    flags
}

/// Refuses what this build cannot carry out, naming the fault.
pub fn check(r: &Resolved) -> Result<(), Failure> {
    for (i, f) in r.scenario.fault.iter().enumerate() {
        let target = r.fault_target(f);
        if in_agent(f.action) && !matches!(target, Some(FaultTarget::Agent(_))) {
            return Err(Failure::bad_input(format!(
                "error: field `fault[{i}].action`: `{}` is carried out by an agent, but the target is `{}`\n  fix: aim `{}` at `agent:NAME`, or use kill, term or stop for the monitor and the world",
                f.action.name(),
                f.target,
                f.action.name()
            )));
        }
    }
    Ok(())
}

struct Planned {
    spec: FaultSpec,
    target: FaultTarget,
    done: bool,
}

/// The faults of a run in step order (the world signals; agents carry out their own and the
/// world records them), and the stopped processes to continue.
pub struct Plan {
    faults: Vec<Planned>,
    /// SIGSTOPped processes and when they get SIGCONT.
    stopped: Vec<(u32, Instant, String)>,
}

impl Plan {
    pub fn new(r: &Resolved) -> Self {
        let mut faults: Vec<Planned> = r
            .scenario
            .fault
            .iter()
            .filter_map(|f| {
                r.fault_target(f).map(|target| Planned {
                    spec: f.clone(),
                    target,
                    done: false,
                })
            })
            .collect();
        faults.sort_by_key(|f| (f.spec.at_step, f.spec.at_round));
        Plan {
            faults,
            stopped: Vec::new(),
        }
    }

    /// How long the world may wait before it must act (continue a stopped process).
    pub fn next_wait(&self, idle: Duration) -> Duration {
        let now = Instant::now();
        self.stopped
            .iter()
            .map(|(_, at, _)| at.saturating_duration_since(now))
            .fold(idle, Duration::min)
    }

    /// Carries out every fault due at `step` (the monitor's last logged step) and
    /// `next_round` (every state labelled below it is logged). Returns true when one was
    /// carried out.
    pub fn due(
        &mut self,
        step: u64,
        next_round: u64,
        children: &Children,
        events: &mut EventLog,
        count: &mut u32,
    ) -> bool {
        let mut any = false;
        for f in self.faults.iter_mut().filter(|f| {
            !f.done
                && (f.spec.at_step.is_some_and(|s| s <= step)
                    || f.spec.at_round.is_some_and(|r| r <= next_round))
        }) {
            f.done = true;
            let (pid, who) = match f.target {
                FaultTarget::World => (std::process::id(), "the world".to_string()),
                FaultTarget::Monitor => (
                    children.pid_of(Role::Monitor).unwrap_or(0),
                    "the monitor".into(),
                ),
                FaultTarget::Agent(k) => (
                    children.pid_of(Role::Agent(k)).unwrap_or(0),
                    f.spec.target.clone(),
                ),
            };
            let signal = match f.spec.action {
                FaultAction::Kill => Some(libc::SIGKILL),
                FaultAction::Term => Some(libc::SIGTERM),
                FaultAction::Stop => Some(libc::SIGSTOP),
                // The agent carried it out itself when it published that step.
                _ => None,
            };
            events.push(WorldEvent::Fault {
                action: f.spec.action.name(),
                target: f.spec.target.clone(),
                at_step: f.spec.at_step,
                at_round: f.spec.at_round,
                step,
                round: next_round,
                pid,
                duration_ms: f.spec.duration_ms,
                by: if signal.is_some() { "world" } else { "agent" },
            });
            *count += 1;
            any = true;
            let Some(signal) = signal else {
                continue;
            };
            tracing::warn!(
                "fault: {} {who} (pid {pid}) at step {step}",
                f.spec.action.name()
            );
            if pid == 0 {
                continue;
            }
            if f.spec.action == FaultAction::Stop {
                let ms = f.spec.duration_ms.unwrap_or(0);
                self.stopped
                    .push((pid, Instant::now() + Duration::from_millis(ms), who));
            }
            // SAFETY: kill has no memory-safety preconditions.
            unsafe {
                libc::kill(pid as i32, signal);
            }
        }
        any
    }

    /// Sends SIGCONT to the stopped processes whose time is up.
    pub fn resume_stopped(&mut self, events: &mut EventLog) {
        let now = Instant::now();
        self.stopped.retain(|(pid, at, who)| {
            if *at > now {
                return true;
            }
            // SAFETY: kill has no memory-safety preconditions; a process that is gone
            // (killed as stalled meanwhile) makes this a no-op.
            unsafe {
                libc::kill(*pid as i32, libc::SIGCONT);
            }
            events.push(WorldEvent::FaultEnd {
                action: "stop",
                process: who.clone(),
                pid: *pid,
            });
            false
        });
    }
}
