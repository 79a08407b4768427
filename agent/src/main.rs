//! lbcs-agent: one swarm of a distributed run. Each round it reads the states of every swarm
//! labelled r from shared memory, computes its own individuals' controllers from L(x), and
//! publishes its state labelled r + 1 — never beyond the world's horizon.

//!
//! Read it in the order of an agent's life: [`ports`] (what it opens), [`start`] (the
//! world's go, the start state), [`handover`] (a successor's recovery), [`rounds`] (the
//! round loop), with [`integration`] (the steppers, round by round) and [`faults`] (the
//! faults it carries out itself).

mod faults;
mod handover;
mod integration;
mod peer_states;
mod ports;
mod round_times;
mod rounds;
mod start;
mod trace_writer;

use std::time::Duration;

use clap::Parser;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::join;
use lbcs::protocol::Phase;
use lbcs::scenario::Resolved;
use lbcs::transport::Participant;

use faults::Faults;
use lbcs::fault::AgentFault;
use ports::Ports;
use rounds::{Plan, Rounds};
use start::Go;

#[derive(Parser, Debug)]
#[command(
    name = "lbcs-agent",
    version,
    about = "One swarm of a distributed lbcs run (spawned by lbcs-world)"
)]
struct Cli {
    /// Run id (lbcs-world prints it; it selects the run's iceoryx2 domain).
    #[arg(long)]
    run: String,
    /// Swarm to serve: its name or its index in the scenario.
    #[arg(long)]
    swarm: String,
    /// This host's iceoryx2 domain in a run spread over several hosts (see `lbcs-world link`);
    /// every process of such a run names the domain of its host.
    #[arg(long)]
    domain: Option<String>,
    /// How long to wait for the run's world to answer, in milliseconds.
    #[arg(long, default_value_t = 10_000)]
    join_timeout_ms: u64,
    /// Rejoin a run in progress: rebuild the state of a lost predecessor from what the world
    /// hands over in shared memory (the world passes this when it restarts an agent; an agent
    /// that finds the run under way does so without it).
    #[arg(long)]
    resume: bool,
    /// A fault this agent carries out itself, `ACTION@STEP[:MS]` (delay, drop, nan, lie, corrupt, panic);
    /// the world passes it from the run's fault plan.
    #[arg(long = "fault", hide = true, value_parser = AgentFault::parse_flag)]
    faults: Vec<AgentFault>,
    /// Pretend to speak another wire layout (hex); only for testing the refusal.
    #[arg(long, hide = true, value_parser = parse_hex)]
    layout_hash: Option<u64>,
    /// Benchmarks only (`lbcs-world bench`): skip the model evaluation and publish zero
    /// velocities, so a round costs only the exchange.
    #[arg(long, hide = true)]
    null_controller: bool,
    /// Pin this agent to the S-th (mod n) of the n CPUs it may run on. `lbcs-world run`
    /// passes it: slot k to agent k to spread the agents (`--pin`), slot 0 to every agent to
    /// pack them onto one CPU (`--placement pack`).
    #[arg(long, hide = true, value_name = "S")]
    cpu_slot: Option<usize>,
    /// Benchmarks only: write every round, one per line: its time (ns between publications)
    /// and the part of it spent waiting for the horizon and the peers' states (ns).
    #[arg(long, hide = true)]
    round_times: Option<std::path::PathBuf>,
    /// Write this agent's track of the run's timeline into this directory when it stops
    /// (`lbcs-world run --trace` passes the run directory's `trace.parts`).
    #[arg(long, hide = true, value_name = "DIR")]
    trace: Option<std::path::PathBuf>,
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
    #[arg(short, long, action = clap::ArgAction::Count)]
    quiet: u8,
}

fn parse_hex(s: &str) -> Result<u64, String> {
    u64::from_str_radix(s.trim_start_matches("0x"), 16).map_err(|e| e.to_string())
}

fn main() {
    let cli = Cli::parse();
    lbcs::cli::init_logging(cli.verbose, cli.quiet);
    lbcs::cli::exit_with(run(&cli));
}

/// The agent's life: join the run, open its ports, await the go, start (or take over from a
/// lost predecessor), then the rounds until the world's stop.
fn run(cli: &Cli) -> CommandResult {
    let mut me = Participant::start(
        &cli.run,
        cli.domain.as_deref(),
        &format!("lbcs-agent:{}", cli.swarm),
    )?;
    let join_timeout = Duration::from_millis(cli.join_timeout_ms);
    let (mut world, r) = join::join(&mut me, join_timeout, cli.layout_hash)?;
    let k = swarm_index(cli, &r)?;
    let name = &r.scenario.swarm[k].name;
    let resume = takes_over(cli, &me, world.phase(), name);
    let ports = Ports::open(&me, &r, k, resume, &cli.run)?;
    // Pinned only now: opening the ports is most of a start-up, and K agents packed onto one
    // CPU would open theirs one after the other.
    let cpus = lbcs::affinity::saved_mask();
    if let Some(slot) = cli.cpu_slot {
        pin(slot, name);
    }
    let guard = ports.inbox.attach()?;
    let Go::Running(go) = start::await_go(&mut world, &ports, &guard, &cli.run)? else {
        return Ok(exit::OK);
    };
    let adaptive = r.scenario.time.integrator == lbcs::integrate::Integrator::Dopri5;
    let mut faults = Faults::new(cli.faults.clone(), name, adaptive);
    let standing = match &ports.recovery {
        Some(recovery) => {
            handover::take_over(&r, &ports, recovery, &mut world, &guard, join_timeout)?
        }
        None => start::publish_start_state(&r, &ports, &mut faults)?,
    };
    let plan = Plan {
        model: &r.model,
        go,
        faults,
        null_controller: cli.null_controller,
        round_times: cli.round_times.as_deref(),
        trace: cli.trace.as_deref(),
        coupling: r.scenario.time.coupling,
        links: lbcs::impairment::Links::of(&r.scenario),
        pace: lbcs::impairment::Pace::new(r.scenario.time.rate, world.clock.go_unix_ns),
        cpus,
    };
    Rounds::new(&ports, &mut world, guard, plan, standing)?.run()
}

/// The index of the swarm `--swarm` names (by name or index).
fn swarm_index(cli: &Cli, r: &Resolved) -> Result<usize, Failure> {
    r.swarm_index(&cli.swarm).ok_or_else(|| {
        let names: Vec<&str> = r.scenario.swarm.iter().map(|s| s.name.as_str()).collect();
        Failure::bad_input(format!(
            "error: flag `--swarm`: `{}` names no swarm of run `{}`\n  fix: use one of {} or an index 0..{}",
            cli.swarm,
            cli.run,
            names.join(", "),
            names.len() - 1
        ))
    })
}

/// Whether this agent takes over from a lost predecessor (and then clears the way for it).
fn takes_over(cli: &Cli, me: &Participant, phase: Phase, name: &str) -> bool {
    // The world starts a run only once every agent has its ports, so one that finds the run
    // going is the successor of a lost agent: the world's own restart passes `--resume`, a
    // successor started on another host (by hand or by its supervisor) needs no flag.
    let resume = cli.resume || phase == Phase::Running;
    if resume {
        if !cli.resume {
            tracing::info!(
                "run {} is under way: agent `{name}` takes over from the world's hand-over",
                cli.run
            );
        }
        // A killed predecessor's ports would refuse this agent its publisher.
        me.domain().cleanup_dead_nodes();
    }
    resume
}

fn pin(slot: usize, name: &str) {
    // The main thread does all the rounds; the others only sleep.
    match lbcs::affinity::pin_to_cpu_slot(slot) {
        Some(cpu) => tracing::debug!("agent `{name}`: pinned to CPU {cpu}"),
        None => {
            tracing::warn!("agent `{name}`: cannot pin to CPU slot {slot}; running unpinned")
        }
    }
}
