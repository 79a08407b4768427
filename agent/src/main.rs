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
mod host;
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
use host::Host;
use lbcs::fault::{AgentFault, FaultSpec, FaultTarget};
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
    /// Swarm to serve: its name or its index in the scenario. Given more than once, this
    /// process serves each of them (a run with doorbells only, see `host`).
    #[arg(long = "swarm", required = true)]
    swarms: Vec<String>,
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
    /// A fault this agent carries out itself, in the `--fault` grammar of `lbcs-world run`
    /// (delay, drop, nan, lie, corrupt, panic; each goes to the swarm it is aimed at); the
    /// world passes it from the run's fault plan.
    #[arg(long = "fault", hide = true, value_parser = FaultSpec::parse)]
    faults: Vec<FaultSpec>,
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
    /// and the part of it spent waiting for the horizon and the peers' states (ns). `{k}` in
    /// the path becomes the swarm's index.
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

/// The process's life: each swarm's, on one thread (see [`host`]).
fn run(cli: &Cli) -> CommandResult {
    let host = Host::new(cli.swarms.len());
    let lives = cli
        .swarms
        .iter()
        .map(|swarm| Box::pin(serve(cli, swarm, &host)) as host::Life<'_>)
        .collect();
    host.run(lives)
}

/// A swarm's life: join the run, open its ports, await the go, start (or take over from a
/// lost predecessor), then the rounds until the world's stop.
async fn serve(cli: &Cli, swarm: &str, host: &Host) -> CommandResult {
    let mut me = Participant::start(
        &cli.run,
        cli.domain.as_deref(),
        &format!("lbcs-agent:{swarm}"),
    )?;
    let join_timeout = Duration::from_millis(cli.join_timeout_ms);
    let (mut world, r) = join::join(&mut me, join_timeout, cli.layout_hash)?;
    let k = swarm_index(cli, swarm, &r)?;
    let laps = cli.round_times.as_deref().map(|path| laps_path(path, k));
    let name = &r.scenario.swarm[k].name;
    let resume = takes_over(cli, &me, world.phase(), name);
    let ports = Ports::open(&me, &r, k, resume, &cli.run)?;
    if host.shares_the_thread() && ports.inbox.doorbell_seen().is_none() {
        return Err(Failure::bad_input(format!(
            "error: flag `--swarm`: one agent process serves several swarms only in a run with doorbells (one host, spawned by `lbcs-world run`); run `{}` has none\n  fix: start one `lbcs-agent` per swarm",
            cli.run
        )));
    }
    // Pinned only once every swarm has its ports: opening the ports is most of a start-up,
    // and K agents packed onto one CPU would open theirs one after the other.
    let cpus = lbcs::affinity::saved_mask();
    if let (Some(slot), true) = (cli.cpu_slot, host.ports_opened()) {
        pin(slot, name);
    }
    let guard = ports.inbox.attach()?;
    let Go::Running(go) = start::await_go(&mut world, &ports, &guard, host, &cli.run).await? else {
        return Ok(exit::OK);
    };
    let adaptive = r.scenario.time.integrator == lbcs::integrate::Integrator::Dopri5;
    let mut faults = Faults::new(faults_of(cli, &r, k)?, name, adaptive);
    let standing = match &ports.recovery {
        Some(recovery) => {
            let link = (&mut world, &guard, host);
            handover::take_over(&r, &ports, recovery, link, join_timeout).await?
        }
        None => start::publish_start_state(&r, &ports, &mut faults)?,
    };
    let plan = Plan {
        model: &r.model,
        go,
        faults,
        null_controller: cli.null_controller,
        round_times: laps.as_deref(),
        trace: cli.trace.as_deref(),
        coupling: r.scenario.time.coupling,
        links: lbcs::impairment::Links::of(&r.scenario),
        pace: lbcs::impairment::Pace::new(r.scenario.time.rate, world.clock.go_unix_ns),
        cpus,
    };
    Rounds::new(&ports, &mut world, guard, plan, standing)?
        .run(host)
        .await
}

/// `--round-times` for swarm k: `{k}` in the path is its index.
fn laps_path(path: &std::path::Path, k: usize) -> std::path::PathBuf {
    path.to_string_lossy().replace("{k}", &k.to_string()).into()
}

/// The faults of `--fault` aimed at swarm k's agent.
fn faults_of(cli: &Cli, r: &Resolved, k: usize) -> Result<Vec<AgentFault>, Failure> {
    cli.faults
        .iter()
        .filter(|f| r.fault_target(f) == Some(FaultTarget::Agent(k)))
        .map(|f| {
            AgentFault::of(f).map_err(|why| {
                Failure::bad_input(format!(
                    "error: flag `--fault`: `{}`: {why}\n  fix: give the step, as `at_step=N`",
                    f.to_flag()
                ))
            })
        })
        .collect()
}

/// The index of the swarm `--swarm` names (by name or index).
fn swarm_index(cli: &Cli, swarm: &str, r: &Resolved) -> Result<usize, Failure> {
    r.swarm_index(swarm).ok_or_else(|| {
        let names: Vec<&str> = r.scenario.swarm.iter().map(|s| s.name.as_str()).collect();
        Failure::bad_input(format!(
            "error: flag `--swarm`: `{}` names no swarm of run `{}`\n  fix: use one of {} or an index 0..{}",
            swarm,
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
