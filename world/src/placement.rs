//! Where `lbcs-world run` puts the agents it spawns: how many swarms each agent process
//! serves ([`SwarmsPerAgent`]) and on which CPU each process runs ([`Placement`]).
//!
//! A lockstep round costs the slower agent's work plus, whenever an agent has to sleep until
//! its peers' states come, a wake-up. Across CPUs a wake-up is an inter-processor interrupt
//! to a halted CPU, which on a virtual machine is a trip through the host: 5–30 µs on the
//! 2-core machines lbcs is measured on (`BENCHMARKS.md`), against 2–4 µs for a switch between
//! two processes on one CPU. Agents with little work per round therefore go faster taking
//! turns on one CPU, and agents with much work faster side by side.

use clap::ValueEnum;
use lbcs::model::Model;

/// The placement a user asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Placement {
    /// When every agent's round is small (see [`PACK_MAX_PAIRS`]): `pack` for a few agents
    /// (see [`PACK_MAX_AGENTS`]), `spread` for more. Else `scheduler`.
    Auto,
    /// Agent k on the (k mod n)-th of the n CPUs the world may use (what `--pin` asks for).
    Spread,
    /// Every agent on the first CPU the world may use.
    Pack,
    /// No pinning: the kernel's scheduler places the agents.
    Scheduler,
}

/// The largest number of pairs an agent may evaluate in a round (its individuals times all
/// individuals) for `auto` to pack the agents: about 6 µs of work at 0.8 ns a pair. Measured
/// on a 2-core VM whose cross-CPU wake-up took 30 µs, two packed agents made 3.9× the steps
/// per second of two spread ones at 2 × 8 individuals (128 pairs an agent), 2.5× at 2 × 32,
/// 1.4× at 2 × 64 (8,192 pairs) and 0.6× at 2 × 128 (32,768 pairs).
pub const PACK_MAX_PAIRS: usize = 8_192;

/// The most agents `auto` packs onto one CPU; more agents with small rounds it spreads.
/// Packed, every wake-up is a switch on one CPU, but the other CPU is left to the monitor and
/// the world; past a few agents the rounds' work and switches fill the one CPU. Measured on
/// the 2-core VM with the state board and the one-wake-up barrier (rings of 8 individuals a
/// swarm, rk4 dt 0.01, rounds/s from the go to the last step, two runs each): K = 2 pack
/// 56,845–57,765 against 44,956–49,058 left to the scheduler, K = 4 34,510–35,542 against
/// 19,321–32,889, K = 8 11,551–12,142 against 15,097–15,635 (spread 16,257–16,611), K = 16
/// 2,804–3,736 against 4,429–5,148. (Before the board, when the exchange grew with K², 8 still
/// packed faster.) Spread, each CPU takes the same share of a round's agents, where the
/// scheduler's split drifts and a CPU that finished its share idles until the other's last
/// agent is done. Rounds/s after start-up (the agents' own round times, dt 0.005, two runs
/// each, spread against scheduler): K = 8 16,160–16,366 against 14,902–15,022, K = 16
/// 6,207–6,325 against 5,870–5,876, K = 32 2,093–2,395 against 1,951–2,140, K = 64 750–950
/// against 663–820.
pub const PACK_MAX_AGENTS: usize = 4;

/// The most pairs any agent evaluates in a round: its individuals times all individuals.
fn most_pairs(model: &Model) -> usize {
    let total = model.individual_count();
    model
        .swarms
        .iter()
        .map(|s| s.count * total)
        .max()
        .unwrap_or(0)
}

/// How many swarms each agent process `lbcs-world run` spawns serves (`--swarms-per-agent`).
///
/// One process per swarm costs every swarm a sleep and a wake-up per lockstep round, and
/// with more swarms than CPUs those switches are most of the round: at K = 32 on 2 cores the
/// futex barrier of 32 processes alone took as long as `reference`'s whole round. An agent
/// process that serves several swarms (see the agent's `host` module) sleeps once a round
/// for all of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwarmsPerAgent {
    /// One per swarm up to [`PACK_MAX_AGENTS`] swarms or with large rounds (as `pack` and
    /// `scheduler` are chosen). Past that, one agent process for all swarms while the whole
    /// round is no more than [`PACK_MAX_PAIRS`] pairs (the largest round `auto` packs onto
    /// one CPU: waking a process on the other CPU would cost more than the half of the round
    /// it takes over), else the swarms split evenly over one agent process per CPU the world
    /// may use. Measured on the 2-core VM, rounds/s of the rings of 8 individuals a swarm
    /// (dt 0.005, the second half of t_end 20, two runs each): K = 8 (4,096 pairs) one
    /// process 41,785–43,024 against two 32,842–33,279; K = 16 (16,384) one 14,625–14,782
    /// against two 15,691–15,763; K = 32 one 4,212–4,585 against two 5,901–5,946. Always one
    /// per swarm where sharing is impossible (see [`SwarmsPerAgent::resolve`]).
    Auto,
    Exactly(usize),
}

impl SwarmsPerAgent {
    /// Reads `auto` or a whole number of at least 1 (`--swarms-per-agent`).
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "auto" => Ok(SwarmsPerAgent::Auto),
            _ => match text.parse::<usize>() {
                Ok(n) if n >= 1 => Ok(SwarmsPerAgent::Exactly(n)),
                _ => Err(format!(
                    "expected `auto` or a whole number of at least 1, got `{text}`"
                )),
            },
        }
    }

    /// How many swarms each agent process serves in a run of `model` on `cpus` CPUs.
    /// Several only where `can_share`: the run's processes are spawned on one host with
    /// doorbells, since only doorbells let one sleep wait for several inboxes.
    pub fn resolve(self, model: &Model, can_share: bool, cpus: usize) -> usize {
        let swarms = model.swarm_count();
        let per = match self {
            _ if !can_share => 1,
            SwarmsPerAgent::Exactly(n) => n,
            SwarmsPerAgent::Auto
                if swarms <= PACK_MAX_AGENTS || most_pairs(model) > PACK_MAX_PAIRS =>
            {
                1
            }
            SwarmsPerAgent::Auto if model.individual_count().pow(2) <= PACK_MAX_PAIRS => swarms,
            SwarmsPerAgent::Auto => swarms.div_ceil(cpus.max(1)),
        };
        per.clamp(1, swarms.max(1))
    }
}

/// The agent processes of a run: which swarms each serves, in order (consecutive swarms, as
/// evenly as `per` allows).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AgentProcesses {
    swarms: Vec<Vec<usize>>,
    process_of: Vec<usize>,
}

impl AgentProcesses {
    pub fn new(swarms: usize, per: usize) -> Self {
        let count = swarms.div_ceil(per.max(1));
        // Evenly: 10 swarms at 4 a process are 4 + 3 + 3, not 4 + 4 + 2.
        let processes: Vec<Vec<usize>> = (0..count)
            .map(|p| (p * swarms / count..(p + 1) * swarms / count).collect())
            .collect();
        let mut process_of = vec![0; swarms];
        for (p, served) in processes.iter().enumerate() {
            for &k in served {
                process_of[k] = p;
            }
        }
        AgentProcesses {
            swarms: processes,
            process_of,
        }
    }

    pub fn count(&self) -> usize {
        self.swarms.len()
    }

    /// The swarms the `p`-th process serves.
    pub fn swarms(&self, p: usize) -> &[usize] {
        &self.swarms[p]
    }

    /// The process that serves swarm k.
    pub fn process_of(&self, k: usize) -> usize {
        self.process_of[k]
    }
}

impl Placement {
    /// What `auto` means for `model`; every other placement stands for itself.
    pub fn resolve(self, model: &Model) -> Placement {
        let most_pairs = most_pairs(model);
        let few = model.swarm_count() <= PACK_MAX_AGENTS;
        match self {
            Placement::Auto if most_pairs > PACK_MAX_PAIRS => Placement::Scheduler,
            Placement::Auto if few => Placement::Pack,
            Placement::Auto => Placement::Spread,
            other => other,
        }
    }

    /// The flag that puts the `p`-th agent process where this placement says (`Auto` must be
    /// resolved first).
    pub fn agent_args(self, p: usize) -> Vec<String> {
        match self {
            Placement::Spread => vec![format!("--cpu-slot={p}")],
            Placement::Pack => vec!["--cpu-slot=0".into()],
            Placement::Scheduler | Placement::Auto => Vec::new(),
        }
    }

    /// Its name on the command line and in `meta.json`.
    pub fn name(self) -> String {
        self.to_possible_value()
            .expect("no placement is hidden from the command line")
            .get_name()
            .to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lbcs::model::{Gains, SwarmParams};
    use nalgebra::Vector2;

    fn model(counts: &[usize]) -> Model {
        let swarm = |&count: &usize| SwarmParams {
            count,
            radius: 0.5,
            target: Vector2::zeros(),
            target_radius: 0.5,
            gains: Gains::PAPER,
        };
        Model::new(counts.iter().map(swarm).collect(), Vec::new())
    }

    #[test]
    fn auto_packs_small_rounds_and_leaves_large_ones_to_the_scheduler() {
        // The paper scenario: 8 individuals an agent, 16 in all.
        assert_eq!(Placement::Auto.resolve(&model(&[8, 8])), Placement::Pack);
        // 64 × 128 = 8,192 pairs is the largest round that packs.
        assert_eq!(Placement::Auto.resolve(&model(&[64, 64])), Placement::Pack);
        assert_eq!(
            Placement::Auto.resolve(&model(&[65, 64])),
            Placement::Scheduler
        );
        // The largest swarm decides: 100 × 110 pairs.
        assert_eq!(
            Placement::Auto.resolve(&model(&[100, 5, 5])),
            Placement::Scheduler
        );
        // Many small swarms fill one CPU: 4 pack, 5 spread.
        assert_eq!(Placement::Auto.resolve(&model(&[8; 4])), Placement::Pack);
        assert_eq!(Placement::Auto.resolve(&model(&[8; 5])), Placement::Spread);
        assert_eq!(Placement::Auto.resolve(&model(&[8; 64])), Placement::Spread);
        // Many swarms with large rounds stay with the scheduler: 8 × 2,048 pairs.
        assert_eq!(
            Placement::Auto.resolve(&model(&[256; 8])),
            Placement::Scheduler
        );
        for p in [Placement::Spread, Placement::Pack, Placement::Scheduler] {
            assert_eq!(p.resolve(&model(&[8, 8])), p);
            assert_eq!(p.resolve(&model(&[100, 100])), p);
        }
    }

    #[test]
    fn names_are_the_command_line_values() {
        let names: Vec<String> = Placement::value_variants()
            .iter()
            .map(|p| p.name())
            .collect();
        assert_eq!(names, ["auto", "spread", "pack", "scheduler"]);
    }

    #[test]
    fn spread_gives_each_agent_its_slot_and_pack_gives_all_the_first() {
        assert_eq!(Placement::Spread.agent_args(3), ["--cpu-slot=3"]);
        assert_eq!(Placement::Pack.agent_args(3), ["--cpu-slot=0"]);
        assert!(Placement::Scheduler.agent_args(3).is_empty());
    }

    #[test]
    fn auto_shares_processes_only_past_a_few_small_swarms_and_only_where_it_can() {
        let auto = SwarmsPerAgent::Auto;
        assert_eq!(auto.resolve(&model(&[8; 4]), true, 2), 1);
        // A whole round of at most 8,192 pairs: one process for every swarm.
        assert_eq!(auto.resolve(&model(&[8; 5]), true, 2), 5);
        assert_eq!(auto.resolve(&model(&[8; 11]), true, 2), 11);
        assert_eq!(auto.resolve(&model(&[8; 12]), true, 2), 6);
        assert_eq!(auto.resolve(&model(&[8; 16]), true, 2), 8);
        assert_eq!(auto.resolve(&model(&[8; 64]), true, 4), 16);
        // Large rounds, or no doorbells: one process per swarm.
        assert_eq!(auto.resolve(&model(&[256; 8]), true, 2), 1);
        assert_eq!(auto.resolve(&model(&[8; 16]), false, 2), 1);
        let four = SwarmsPerAgent::Exactly(4);
        assert_eq!(
            four.resolve(&model(&[8; 3]), true, 2),
            3,
            "at most every swarm"
        );
        assert_eq!(four.resolve(&model(&[8; 16]), false, 2), 1);
        assert_eq!(SwarmsPerAgent::parse("auto"), Ok(auto));
        assert_eq!(SwarmsPerAgent::parse("4"), Ok(four));
        assert!(SwarmsPerAgent::parse("0").is_err());
        assert!(SwarmsPerAgent::parse("two").is_err());
    }

    #[test]
    fn processes_take_consecutive_swarms_as_evenly_as_they_can() {
        let p = AgentProcesses::new(10, 4);
        assert_eq!(p.count(), 3);
        assert_eq!(p.swarms(0), [0, 1, 2]);
        assert_eq!(p.swarms(1), [3, 4, 5]);
        assert_eq!(p.swarms(2), [6, 7, 8, 9]);
        assert_eq!(p.process_of(5), 1);
        let one_each = AgentProcesses::new(3, 1);
        assert_eq!(one_each.count(), 3);
        assert_eq!(one_each.swarms(2), [2]);
    }
}
