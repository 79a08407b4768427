//! lbcs-world: the command users run. It validates scenarios, evaluates the model, integrates
//! the reference in one process, and (with `run`) spawns and supervises a distributed run.

mod bench;
mod child_exits;
mod children;
mod clean;
mod events;
mod faults;
mod floor_services;
mod handover;
mod link;
mod placement;
mod ports;
mod reference;
mod replay;
mod report;
mod run;
mod supervise;
mod sweep;
mod timeline;

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use lbcs::error::{CommandResult, exit};
use lbcs::scenario::{self, Overrides, Resolved};

#[derive(Parser, Debug)]
#[command(
    name = "lbcs-world",
    version,
    about = "Run LbCS swarm scenarios: reference, distributed run, checks"
)]
struct Cli {
    /// More log output (-v debug, -vv trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Less log output.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    quiet: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the scenario distributed: one agent process per swarm and a monitor, in lockstep
    /// over iceoryx2 shared memory; writes the run directory.
    Run(RunCommand),
    /// Integrate the scenario in one process (no IPC) and write the run directory.
    Reference(RunArgs),
    /// Re-execute a run in one process from its scenario.toml and inputs.csv, and check that
    /// its lyapunov.csv, swarms.csv, trajectory.csv and clearance.csv come out byte for byte
    /// (exit 1 naming the first step that differs).
    Replay(replay::ReplayArgs),
    /// Print L, ∇L and the parts at the start configuration as JSON.
    Eval {
        /// Scenario file (default: the embedded paper scenario).
        scenario: Option<PathBuf>,
    },
    /// Validate a scenario file and say what it describes.
    Check {
        /// Scenario file.
        scenario: PathBuf,
    },
    /// Print the default (paper) scenario with comments.
    Scenario,
    /// Measure latency and throughput: the iceoryx2 floor, the lockstep round, payload size
    /// against a Unix-socket baseline, run against reference; writes bench.json, bench.md
    /// and latency.png.
    Bench {
        /// A smaller measurement that finishes in under a minute.
        #[arg(long)]
        quick: bool,
        /// Directory for the results (default: runs/bench-<UTC timestamp>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Base of the run ids of the bench's iceoryx2 domains (one per measurement).
        #[arg(long)]
        run_id: Option<String>,
        /// Keep the timeline of each lockstep row, `trace-<row>.json` in the results (see
        /// `run --trace`): where each round of the exchange goes.
        #[arg(long)]
        trace: bool,
    },
    /// Join this host's iceoryx2 domain of a run to the other hosts' over Zenoh (iceoryx2's
    /// link tunnel); runs until the run stops. Needs the `tunnel` feature.
    Link(link::LinkArgs),
    /// Remove what runs whose world is gone (killed, say) left behind: their shared memory
    /// and registry entries.
    ///
    /// Removes the iceoryx2 files in /dev/shm (lbcs's iceoryx2 root path included) and the run
    /// registry entries of runs whose world is gone, and says what it removed (run id, files,
    /// bytes) and the total. A run that is alive, or another user's, is never touched. Every
    /// `run`, `link` and `lbcs-monitor watch` does this first.
    Clean {
        /// Only list what would be removed; change nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// A campaign: the runs of the product of scenario values (`--set KEY=V1,V2,…`) times
    /// seeds, up to J at once; writes sweep.csv, sweep.png and a run directory per run.
    /// `sweep merge DIR… --out DIR` merges the directories of a sweep's shards.
    Sweep(sweep::SweepCommand),
    /// The other process of a bench measurement (started by `bench`).
    #[command(hide = true)]
    BenchPeer(bench::PeerArgs),
}

#[derive(Args, Debug)]
struct RunCommand {
    #[command(flatten)]
    args: RunArgs,
    /// Do not spawn the agents and the monitor: wait for them to be started by hand and
    /// print the command line each one needs.
    #[arg(long)]
    no_spawn: bool,
    /// Run id (selects the run's iceoryx2 domain); default: <name>-<UTC timestamp>-<pid>.
    #[arg(long)]
    run_id: Option<String>,
    /// Pin agent k to the (k mod n)-th of the n CPUs the world may use: agents that wake
    /// each other then run side by side instead of taking turns on one core. The same as
    /// `--placement spread`.
    #[arg(long, conflicts_with = "placement")]
    pin: bool,
    /// Where the spawned agents run: `auto` packs them onto one CPU when every agent's
    /// round is small (its individuals times all individuals at most 8,192 pairs), where
    /// a switch between them is cheaper than waking another CPU, and leaves them to the
    /// scheduler otherwise; `spread` is `--pin`; `pack` puts every agent on one CPU;
    /// `scheduler` pins nothing (nor does `--no-spawn`: whoever starts the processes places
    /// them).
    #[arg(long, value_enum, default_value_t = placement::Placement::Auto)]
    placement: placement::Placement,
    /// How many swarms each agent process serves: `auto` gives each swarm its own process up
    /// to 4 swarms (or when a swarm's round is large); past that one process serves them all
    /// while the whole round is small (at most 8,192 pairs), else they split over one
    /// process per CPU. A process sleeps once a round for all of its swarms rather than once
    /// per swarm. Several swarms share a process only in a run spawned on one host with
    /// doorbells. A fault aimed at one of them (kill, stop, a stall) hits the whole process.
    #[arg(long, default_value = "auto", value_parser = placement::SwarmsPerAgent::parse)]
    swarms_per_agent: placement::SwarmsPerAgent,
    /// Wake the agents and the monitor through iceoryx2's event services, as a run with
    /// --no-spawn or across hosts does, instead of the doorbell page the world hands the
    /// processes it spawns (for comparison, or for outside tools that listen to every
    /// wake-up).
    #[arg(long)]
    no_doorbells: bool,
    /// This host's iceoryx2 domain, for a run spread over several hosts joined by
    /// `lbcs-world link` (every process of such a run names its host's domain).
    #[arg(long)]
    domain: Option<String>,
    /// A swarm whose agent runs on another host (repeatable; needs --domain): the world
    /// does not spawn it and waits for it to join through the link.
    #[arg(long = "remote", requires = "domain")]
    remote: Vec<String>,
    /// Benchmarks only: an extra argument for every agent (in `--round-times`, `{k}`
    /// becomes each swarm's index).
    #[arg(long = "agent-arg", hide = true, allow_hyphen_values = true)]
    agent_args: Vec<String>,
    /// Benchmarks only: an extra argument for the monitor.
    #[arg(long = "monitor-arg", hide = true, allow_hyphen_values = true)]
    monitor_args: Vec<String>,
    /// Write the run's timeline to `trace.json` in the run directory (Chrome trace events,
    /// for Perfetto): a track per process, every agent's rounds split into their phases.
    #[arg(long)]
    trace: bool,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Scenario file (default: the embedded paper scenario).
    scenario: Option<PathBuf>,
    /// Run directory (default: runs/<name>-<UTC timestamp>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Step size (initial step for dopri5).
    #[arg(long, allow_negative_numbers = true)]
    dt: Option<f64>,
    /// Simulated end time.
    #[arg(long = "t-end", allow_negative_numbers = true)]
    t_end: Option<f64>,
    /// euler | rk4 | dopri5.
    #[arg(long)]
    integrator: Option<String>,
    /// Fault to inject, e.g. "kill agent:red at_step=500" (repeatable).
    #[arg(long = "fault")]
    faults: Vec<String>,
    /// Draw N random faults from the scenario's seed (run only; see the README).
    #[arg(long)]
    chaos: Option<u32>,
    /// never | on-failure.
    #[arg(long)]
    restart: Option<String>,
    /// Rounds the agents may run ahead of the monitor (1 = strict barrier).
    #[arg(long, allow_negative_numbers = true)]
    window: Option<u64>,
    /// Print summary.json on stdout instead of the human summary.
    #[arg(long)]
    json: bool,
}

impl RunArgs {
    fn overrides(&self) -> Overrides {
        Overrides {
            dt: self.dt,
            t_end: self.t_end,
            integrator: self.integrator.clone(),
            restart: self.restart.clone(),
            window: self.window,
            faults: self.faults.clone(),
            chaos: self.chaos,
        }
    }

    fn load(&self) -> Result<Resolved, lbcs::error::Failure> {
        scenario::load(self.scenario.as_deref(), &self.overrides())
    }

    fn out_dir(&self, resolved: &Resolved) -> PathBuf {
        self.out
            .clone()
            .unwrap_or_else(|| lbcs::rundir::default_run_dir(&resolved.scenario.name))
    }
}

fn main() {
    let cli = Cli::parse();
    lbcs::cli::init_logging(cli.verbose, cli.quiet);
    lbcs::cli::exit_with(dispatch(cli.command));
}

/// `lbcs-world run`: the scenario, the swarms on other hosts and the placement resolved.
fn run_command(cmd: RunCommand) -> CommandResult {
    // From the start, not from the first wait: a Ctrl-C while the run's domain is being made
    // must stop the run in order (exit 130, nothing left in shared memory), not kill it.
    lbcs::transport::catch_termination_signals();
    let RunCommand {
        args,
        no_spawn,
        run_id,
        pin,
        placement,
        swarms_per_agent,
        no_doorbells,
        domain,
        remote,
        agent_args,
        monitor_args,
        trace,
    } = cmd;
    let r = args.load()?;
    let remote = remote
        .iter()
        .map(|name| {
            r.swarm_index(name).ok_or_else(|| {
                lbcs::error::Failure::bad_input(format!(
                    "error: flag `--remote`: `{name}` names no swarm of the scenario\n  fix: use one of {}",
                    r.scenario
                        .swarm
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    // Processes started by hand (`--no-spawn`) are placed by whoever starts them.
    let placement = match (no_spawn, pin) {
        (true, _) => placement::Placement::Scheduler,
        (false, true) => placement::Placement::Spread,
        (false, false) => placement.resolve(&r.model),
    };
    let opts = run::RunOptions {
        out: args.out_dir(&r),
        run_id,
        no_spawn,
        doorbells: !no_doorbells,
        domain,
        remote,
        agent_args,
        swarms_per_agent,
        monitor_args,
        placement,
        trace,
    };
    run::run(&r, &opts, args.json)
}

fn dispatch(command: Command) -> CommandResult {
    match command {
        Command::Scenario => {
            lbcs::cli::print_stdout(scenario::PAPER_TOML);
            Ok(exit::OK)
        }
        Command::Check { scenario: path } => {
            let r = scenario::load(Some(&path), &Overrides::default())?;
            lbcs::cli::print_stdout(&format!(
                "{}\n",
                report::describe(&r, &path.display().to_string())
            ));
            Ok(exit::OK)
        }
        Command::Eval { scenario: path } => {
            let r = scenario::load(path.as_deref(), &Overrides::default())?;
            lbcs::cli::print_stdout(&format!("{}\n", report::eval_json(&r)));
            Ok(exit::OK)
        }
        Command::Run(cmd) => run_command(cmd),
        Command::Bench {
            quick,
            out,
            run_id,
            trace,
        } => bench::bench(&bench::BenchOptions {
            quick,
            out: out.unwrap_or_else(|| lbcs::rundir::default_run_dir("bench")),
            run_id,
            trace,
        }),
        Command::BenchPeer(args) => bench::peer(&args),
        Command::Link(args) => link::link(&args),
        Command::Clean { dry_run } => clean::clean(dry_run),
        Command::Replay(args) => replay::replay(&args),
        Command::Sweep(cmd) => sweep::command(cmd),
        Command::Reference(args) => {
            let r = args.load()?;
            if !r.scenario.fault.is_empty() {
                tracing::warn!(
                    "reference runs no processes: its {} fault(s) are ignored",
                    r.scenario.fault.len()
                );
            }
            let out = args.out_dir(&r);
            let summary = reference::run(&r, &out)?;
            report::draw_plots(&out);
            report::export_mcap(&out, &r);
            report::print_summary(&summary, &out, args.json);
            Ok(summary.verdict.exit_code())
        }
    }
}
