//! lbcs-monitor: follows a distributed run from shared memory, the run's independent judge.
//! It logs every step from the published positions, checking every claim the agents make
//! about them — T and the collision-set minima at every step in O(N log N), S and every
//! velocity every `verify_every` steps with the O(N²) model — bit for bit ([`verify`]),
//! writes the run directory's logs, reports violations (a wrong claim is a `mismatch`), and
//! tells the world how far it has logged so the agents never run more than a window ahead of
//! it.
//!
//! A run, step by step: [`ports`] opens what it reads and publishes, [`resume`] finds where
//! logging starts (or goes on, after a lost monitor), [`follow`] awaits the rounds and hands
//! every completed step to the [`logger`], which has [`verify`] judge it, and `run` writes
//! the summary and the plots at the end. [`plot`] and [`watch`] are the subcommands.

mod export;
mod follow;
mod foxglove_schemas;
mod logger;
mod plot;
mod ports;
mod resume;
mod run_files;
mod timeline;
mod verify;
mod watch;

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use clap::Parser;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::join;
use lbcs::protocol::StopReason;
use lbcs::rundir::files::SUMMARY_JSON;
use lbcs::rundir::{Outcome, RunEnd, write_json};
use lbcs::scenario::Resolved;
use lbcs::transport::{self, Participant};

use crate::follow::{Followed, Follower, Stop};
use crate::ports::Ports;

#[derive(Parser, Debug)]
#[command(
    name = "lbcs-monitor",
    version,
    about = "Logs L(x) and checks the collision sets of a distributed lbcs run (spawned by lbcs-world)",
    subcommand_negates_reqs = true,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Sub>,
    /// Run id (lbcs-world prints it; it selects the run's iceoryx2 domain).
    #[arg(long, required = true)]
    run: Option<String>,
    /// Run directory to write.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// This host's iceoryx2 domain in a run spread over several hosts (see `lbcs-world link`).
    #[arg(long)]
    domain: Option<String>,
    /// How long to wait for the run's world to answer, in milliseconds.
    #[arg(long, default_value_t = 10_000)]
    join_timeout_ms: u64,
    /// Rejoin a run in progress after a lost monitor: keep its logs up to their last whole
    /// step and go on from shared memory (the world passes this when it restarts a monitor).
    #[arg(long)]
    resume: bool,
    /// Write the monitor's track of the run's timeline into this directory when it stops
    /// (`lbcs-world run --trace` passes the run directory's `trace.parts`).
    #[arg(long, hide = true, value_name = "DIR")]
    trace: Option<PathBuf>,
    /// Believe what the agents publish about their swarms instead of checking it (benchmarks
    /// only: the price of the monitor's own checks).
    #[arg(long, hide = true)]
    trust_agents: bool,
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
    #[arg(short, long, action = clap::ArgAction::Count)]
    quiet: u8,
}

#[derive(clap::Subcommand, Debug)]
enum Sub {
    /// Redraw the plots of a run directory from its files alone.
    Plot {
        /// The run directory.
        dir: PathBuf,
    },
    /// Write a run directory as one MCAP file for Foxglove (the scene, L and the clearances,
    /// each swarm, the events), from its files alone.
    Export {
        /// The run directory.
        dir: PathBuf,
        /// The MCAP file to write (default: DIR/run.mcap).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Show a live status line of a run in progress (read-only); without RUN_ID, list the
    /// runs in progress.
    Watch {
        /// Run id, as `lbcs-world run` prints it (or `watch` lists it).
        run_id: Option<String>,
        /// Refresh period of the status line, in milliseconds.
        #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(10..=60_000))]
        interval_ms: u64,
        /// How long to wait for the run to answer, in milliseconds.
        #[arg(long, default_value_t = 2_000)]
        join_timeout_ms: u64,
        /// Print one status line and exit.
        #[arg(long)]
        once: bool,
    },
}

fn main() {
    let cli = Cli::parse();
    lbcs::cli::init_logging(cli.verbose, cli.quiet);
    let result = match (&cli.command, &cli.run, &cli.out) {
        (Some(Sub::Plot { dir }), _, _) => plot::render(dir).map(|files| {
            lbcs::cli::print_stdout(&format!(
                "wrote {} in {}\n",
                files.join(", "),
                dir.display()
            ));
            exit::OK
        }),
        (Some(Sub::Export { dir, out }), _, _) => export::export(dir, out.as_deref()).map(|done| {
            let total: u64 = done.messages.values().sum();
            lbcs::cli::print_stdout(&format!(
                "wrote {} ({total} messages on {} topics)\n",
                done.path.display(),
                done.messages.len()
            ));
            exit::OK
        }),
        (
            Some(Sub::Watch {
                run_id,
                interval_ms,
                join_timeout_ms,
                once,
            }),
            _,
            _,
        ) => watch::watch(&watch::WatchArgs {
            run_id: run_id.clone(),
            interval: Duration::from_millis(*interval_ms),
            join_timeout: Duration::from_millis(*join_timeout_ms),
            once: *once,
        }),
        (None, Some(run_id), Some(out)) => run(&cli, run_id, out),
        _ => Err(Failure::bad_input(
            "error: give --run and --out, or a subcommand (plot, export, watch)",
        )),
    };
    lbcs::cli::exit_with(result);
}

/// Follows run `run_id` and writes its run directory `out`.
fn run(cli: &Cli, run_id: &str, out: &Path) -> CommandResult {
    let (resume, trace) = (cli.resume, cli.trace.as_deref());
    let mut me = Participant::start(run_id, cli.domain.as_deref(), transport::MONITOR_NODE)?;
    let join_timeout = Duration::from_millis(cli.join_timeout_ms);
    let (world, r) = join::join(&mut me, join_timeout, None)?;
    let ports = Ports::open(&me, &r, resume)?;
    let guard = ports.inbox.attach()?;
    let (log, inputs, cursor) = resume::open(out, &r, resume)?;
    let follower = Follower::new(
        &r,
        &ports,
        world,
        (log, inputs),
        cursor,
        me.is_spread_over_hosts(),
    )
    .trusting_agents(cli.trust_agents)
    .traced(trace.is_some());
    let followed = follower.follow(&guard)?;
    let code = match followed.stop {
        Stop::Terminated => exit::INTERRUPTED,
        // The summary says so (faulted, "the world disappeared"); so does the exit code.
        Stop::WorldLost => exit::RUNTIME_FAULT,
        Stop::World(_) => exit::OK,
    };
    if let Some(dir) = trace {
        followed.timeline.write(dir)?;
    }
    write_summary(out, &r, followed)?;
    if let Err(f) = plot::render(out) {
        tracing::warn!("{}", f.message);
    }
    Ok(code)
}

/// Finishes the logs and writes `summary.json`: how the run ended and what it took.
fn write_summary(out: &Path, r: &Resolved, followed: Followed) -> Result<(), Failure> {
    let Followed {
        stop,
        log,
        progress,
        adaptive,
        abort_reason,
        clock,
        timeline: _,
        deadline_misses,
        last_logged_unix_ns,
    } = followed;
    let (outcome, reason) = outcome(&stop, abort_reason);
    let now_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let wall_s = now_ns.saturating_sub(clock.started_unix_ns) as f64 * 1e-9;
    let rounds = progress.next_round.saturating_sub(1);
    let mut summary = log.finish(RunEnd {
        outcome,
        reason,
        mode: "run".into(),
        integrator: r.scenario.time.integrator.name().into(),
        dt: r.scenario.time.dt,
        rounds,
        wall_s,
        accepted_steps: adaptive.as_ref().map_or(progress.step, |c| c.accepted),
        rejected_steps: adaptive.as_ref().map_or(0, |c| c.rejected),
        restarts: u64::from(clock.restarts),
        faults: u64::from(clock.faults),
    })?;
    summary.monitor_cpu_s = Some(own_cpu_s());
    summary.deadline_misses = (r.scenario.time.rate > 0.0).then_some(deadline_misses);
    summary.wall_from_go_s = (last_logged_unix_ns > 0 && clock.go_unix_ns > 0)
        .then(|| last_logged_unix_ns.saturating_sub(clock.go_unix_ns) as f64 * 1e-9);
    write_json(&out.join(SUMMARY_JSON), &summary)
}

/// CPU seconds (user + system) this process has used.
fn own_cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct it is given; zeroed is a valid rusage.
    let ru = unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut ru);
        ru
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(ru.ru_utime) + s(ru.ru_stime)
}

/// The run's outcome and its reason, from why the monitor stopped (`abort_reason`: why an
/// aborted run stopped when it was not a violation).
fn outcome(stop: &Stop, abort_reason: String) -> (Outcome, String) {
    match stop {
        Stop::World(StopReason::Finished) => (Outcome::Finished, String::new()),
        Stop::World(StopReason::Aborted) => (Outcome::Aborted, abort_reason),
        Stop::World(StopReason::Faulted) => (
            Outcome::Faulted,
            "the world stopped the run after a fault".to_string(),
        ),
        Stop::World(StopReason::Interrupted) => (Outcome::Interrupted, "interrupted".to_string()),
        Stop::Terminated => (
            Outcome::Interrupted,
            "the monitor was terminated".to_string(),
        ),
        Stop::WorldLost => (Outcome::Faulted, "the world disappeared".to_string()),
    }
}
