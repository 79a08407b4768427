//! `--chaos N`: random faults drawn from the scenario's seed.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use super::schema::{Scenario, fixed_steps};
use crate::fault::{FaultAction, FaultSpec};

/// Most random faults `--chaos` draws.
pub const MAX_CHAOS: u32 = 100;

/// `n` faults drawn from the scenario's seed on a stream of their own (the same seed gives
/// the same faults; they land in the resolved scenario, which repeats them). Each is one the
/// run survives unchanged — kill, term, a short stop or a panic of an agent or the monitor,
/// or a delay — at a step in the first 90 % of the run.
pub fn chaos_faults(s: &Scenario, n: u32) -> Vec<FaultSpec> {
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    rng.set_stream(u64::MAX - 1);
    let mut pick = |below: u64| rng.next_u64() % below.max(1);
    let steps = fixed_steps(&s.time);
    let swarms = s.swarm.len() as u64;
    let stop_ms = (s.supervision.stall_timeout_ms / 4).max(1);
    (0..n)
        .map(|_| {
            let (action, duration_ms) = match pick(5) {
                0 => (FaultAction::Kill, None),
                1 => (FaultAction::Term, None),
                2 => (FaultAction::Stop, Some(stop_ms)),
                3 => (FaultAction::Panic, None),
                _ => (FaultAction::Delay, Some(50)),
            };
            let agents_only = matches!(action, FaultAction::Panic | FaultAction::Delay);
            let k = pick(if agents_only { swarms } else { swarms + 1 });
            let target = if k == swarms {
                "monitor".to_string()
            } else {
                format!("agent:{}", s.swarm[k as usize].name)
            };
            FaultSpec {
                at_step: Some(1 + pick((steps * 9 / 10).max(1))),
                at_round: None,
                target,
                action,
                duration_ms,
            }
        })
        .collect()
}
