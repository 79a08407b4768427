//! `lbcs-world run`: the distributed run. The world creates the run's iceoryx2 domain and
//! services, spawns the monitor and one agent per swarm in their own process group, lets the
//! agents run up to a horizon `window` rounds ahead of what the monitor has logged (see
//! `crate::supervise`), and stops everyone with the stop ladder at the end, on a fault or on
//! Ctrl-C.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use lbcs::doorbell;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::fault::FaultTarget;
use lbcs::protocol::{Phase, StopReason};
use lbcs::rundir::files::{EVENTS_JSONL, META_JSON, SUMMARY_JSON};
use lbcs::rundir::{Meta, Summary, Verdict, write_json};
use lbcs::scenario::Resolved;
use lbcs::trace::TRACE_JSON;
use lbcs::transport::{self, Wakeups};

use crate::children::{Children, LaunchArgs, Launcher, Role, STOP_GRACE};
use crate::events::EventLog;
use crate::faults;
use crate::placement::{AgentProcesses, Placement, SwarmsPerAgent};
use crate::ports::WorldPorts;
use crate::supervise::{ByHand, Ending, Supervisor};
use crate::timeline::Timeline;

/// How long a world of a run spread over hosts repeats its stop command.
const STOP_REPEAT: Duration = Duration::from_millis(500);

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out: PathBuf,
    pub run_id: Option<String>,
    pub no_spawn: bool,
    /// Whether the processes this world spawns on one host share a doorbell page (see
    /// lbcs::doorbell); `--no-doorbells` turns it off.
    pub doorbells: bool,
    /// This world's iceoryx2 domain in a run spread over hosts (`--domain`).
    pub domain: Option<String>,
    /// Swarms whose agents run on other hosts (`--remote`): never spawned, never restarted.
    pub remote: Vec<usize>,
    /// Extra arguments for every spawned agent (`lbcs-world bench`: the null controller,
    /// the round times).
    pub agent_args: Vec<String>,
    /// How many swarms each spawned agent process serves (`--swarms-per-agent`).
    pub swarms_per_agent: SwarmsPerAgent,
    /// Extra arguments for the monitor (`lbcs-world bench`: `--trust-agents`).
    pub monitor_args: Vec<String>,
    /// Where the spawned agents run, resolved (see `crate::placement`); `meta.json` records it.
    pub placement: Placement,
    /// `--trace`: write the run's timeline, `trace.json` (see `crate::timeline`).
    pub trace: bool,
}

impl RunOptions {
    /// Whether the run's processes share a doorbell page: all of them spawned by this world,
    /// on one host, with doorbells not turned off.
    fn spawns_with_doorbells(&self) -> bool {
        self.doorbells && !self.no_spawn && self.domain.is_none() && self.remote.is_empty()
    }
}

pub fn run(r: &Resolved, opts: &RunOptions, json: bool) -> CommandResult {
    faults::check(r)?;
    refuse_remote_faults(r, opts)?;
    let processes = agent_processes(r, opts)?;
    let process_count = processes.count();
    lbcs::cli::private_files();
    crate::clean::before_starting();
    let mut log = EventLog::start();
    let run_id = run_id_of(r, opts);
    let out = &opts.out;
    std::fs::create_dir_all(out)
        .map_err(|e| lbcs::error::io_failure("create directory", out, e))?;
    // A stale summary from an earlier run in the same place must not be taken for this one.
    let summary_path = out.join(SUMMARY_JSON);
    let _ = std::fs::remove_file(&summary_path);
    let (domain, bells_fd) = run_domain(&run_id, opts, r)?;
    write_meta(r, opts, &domain, process_count)?;

    let started = Instant::now();
    let mut timeline = opts.trace.then(|| Timeline::start(out)).transpose()?;
    let (mut ports, inbox) = WorldPorts::create(r, &domain)?;
    let _listed = list_run(r, &domain, out);
    let launcher = Launcher::new(
        r,
        &run_id,
        out,
        LaunchArgs {
            domain: opts.domain.as_deref(),
            extra_agent_args: &opts.agent_args,
            processes,
            placement: opts.placement,
            extra_monitor_args: &opts.monitor_args,
            agent_faults: faults::agent_flags(r),
            trace: timeline.as_ref().map(Timeline::parts_dir),
        },
    );
    let mut children = Children::new(bells_fd);
    let local: Vec<usize> = (0..r.model.swarm_count())
        .filter(|k| !opts.remote.contains(k))
        .collect();
    print_commands_to_start(opts, &run_id, &launcher, &local);
    if !opts.no_spawn {
        spawn_everyone(&mut ports, &mut children, &launcher, &local)?;
    }
    tracing::info!(
        "run {run_id}: {} swarms, {} agent processes and a monitor, results in {}",
        r.model.swarm_count(),
        process_count,
        out.display()
    );

    let by_hand = ByHand {
        no_spawn: opts.no_spawn,
        remote: &opts.remote,
    };
    let ending = Supervisor::new(r, &mut ports, &mut children, &launcher, &mut log, by_hand)
        .traced(timeline.as_mut())
        .supervise(&inbox, started)
        .unwrap_or_else(|f| Ending::faulted(f.message));
    if let Some(timeline) = timeline.as_mut() {
        timeline.stopping();
    }
    stop_everyone(&mut ports, &mut children, &ending, opts.no_spawn)?;
    let run_domain = ports.node.domain().clone();
    drop(inbox);
    drop(ports);
    // What the children the stop ladder killed left in the domain (and, once nobody is in it,
    // the rest of the domain): no later run opens this domain again.
    let cleared = transport::cleanup::clear_domain(&run_domain);
    tracing::debug!("removed {cleared} files the run's processes left in its domain");
    // The monitor owns events.jsonl while the run goes; the world's own events (faults,
    // losses, restarts) go after it, once every child has exited.
    log.append_to(&out.join(EVENTS_JSONL))?;
    crate::report::export_mcap(out, r);
    if let Some(timeline) = timeline {
        let bytes = timeline.finish(out)?;
        tracing::info!(
            "wrote {} ({:.1} MB)",
            out.join(TRACE_JSON).display(),
            bytes as f64 / 1e6
        );
    }
    finish(r, out, &summary_path, &ending, started, json)
}

/// Which swarms each agent process serves: several only in a run spawned on one host with
/// doorbells (see [`SwarmsPerAgent::resolve`]); a number the user gave that this run cannot
/// honour is refused, not ignored.
fn agent_processes(r: &Resolved, opts: &RunOptions) -> Result<AgentProcesses, Failure> {
    let can_share = opts.spawns_with_doorbells();
    if let (SwarmsPerAgent::Exactly(n @ 2..), false) = (opts.swarms_per_agent, can_share) {
        let why = if opts.no_spawn {
            "--no-spawn"
        } else if !opts.remote.is_empty() {
            "--remote"
        } else if opts.domain.is_some() {
            "--domain"
        } else {
            "--no-doorbells"
        };
        return Err(Failure::bad_input(format!(
            "error: flag `--swarms-per-agent`: {n} swarms per agent process need a run whose processes the world spawns on one host with doorbells, which {why} rules out\n  fix: drop `--swarms-per-agent` (or give 1), or drop {why}"
        )));
    }
    let cpus = lbcs::affinity::allowed_cpus().map_or(1, |c| c.len());
    let per = opts.swarms_per_agent.resolve(&r.model, can_share, cpus);
    Ok(AgentProcesses::new(r.model.swarm_count(), per))
}

/// A fault aimed at an agent on another host cannot be carried out from here.
fn refuse_remote_faults(r: &Resolved, opts: &RunOptions) -> Result<(), Failure> {
    for (i, f) in r.scenario.fault.iter().enumerate() {
        if let Some(FaultTarget::Agent(k)) = r.fault_target(f)
            && opts.remote.contains(&k)
        {
            return Err(Failure::bad_input(format!(
                "error: field `fault[{i}].target`: agent `{}` runs on another host (--remote), where this world can inject no fault\n  fix: inject faults into the processes this world spawns, or by hand on that host",
                r.scenario.swarm[k].name
            )));
        }
    }
    Ok(())
}

fn run_id_of(r: &Resolved, opts: &RunOptions) -> String {
    match &opts.run_id {
        Some(id) => id.clone(),
        None => format!(
            "{}-{}-{:x}",
            r.scenario.name,
            lbcs::rundir::utc_timestamp(SystemTime::now(), false),
            std::process::id()
        ),
    }
}

/// The run's domain with its wake-ups, and the doorbell page's descriptor if it has one.
fn run_domain(
    run_id: &str,
    opts: &RunOptions,
    r: &Resolved,
) -> Result<(transport::Domain, Option<i32>), Failure> {
    let domain =
        transport::Domain::new(run_id, opts.domain.as_deref())?.with_swarms(r.model.swarm_count());
    // One host and every process spawned here: they share a doorbell page, handed to each
    // child (see lbcs::doorbell), and a lockstep's state board after it (lbcs::board).
    let wakeups = match opts.spawns_with_doorbells() {
        false => Wakeups::Events,
        true => Wakeups::fresh_doorbells(lbcs::board::counts_on_board(r).as_deref())?,
    };
    let bells_fd = wakeups.doorbells().map(doorbell::Doorbells::fd);
    Ok((domain.with_wakeups(wakeups), bells_fd))
}

fn write_meta(
    r: &Resolved,
    opts: &RunOptions,
    domain: &transport::Domain,
    agent_processes: usize,
) -> Result<(), Failure> {
    let name = |s: &str| Some(s.to_string());
    let meta = Meta {
        iceoryx2_prefix: Some(domain.prefix().to_string()),
        iceoryx2_root_path: Some(transport::leftovers::ICEORYX2_ROOT_PATH.into()),
        wake_ups: match domain.wakeups().doorbells() {
            Some(_) => name("doorbells"),
            None => name("iceoryx2 events"),
        },
        peer_states: match domain.has_state_board(r) {
            true => name("state board"),
            false => name("subscriptions"),
        },
        placement: Some(opts.placement.name()),
        agent_processes: Some(agent_processes),
        ..Meta::new(domain.run_id(), "run", r)
    };
    write_json(&opts.out.join(META_JSON), &meta)
}

/// Lets `lbcs-monitor watch` find the run, and the cleaner find its domain if this world is
/// killed; a run it cannot list still runs.
fn list_run(
    r: &Resolved,
    domain: &transport::Domain,
    out: &Path,
) -> Option<lbcs::runs::Registration> {
    let world_pid = std::process::id();
    lbcs::runs::register(&lbcs::runs::RunEntry {
        run_id: domain.run_id().to_string(),
        world_pid,
        world_start_ticks: lbcs::runs::process_start_ticks(world_pid),
        iceoryx2_prefix: Some(domain.prefix().to_string()),
        scenario: r.scenario.name.clone(),
        swarms: r.model.swarm_count(),
        individuals: r.start.iter().map(|p| p.len()).sum(),
        started: lbcs::rundir::utc_timestamp(SystemTime::now(), true),
        out: std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf()),
    })
    .inspect_err(|f| tracing::warn!("{}", f.message))
    .ok()
}

/// Tells the user what to start by hand: everything with `--no-spawn`, the agents on
/// other hosts with `--remote`.
fn print_commands_to_start(opts: &RunOptions, run_id: &str, launcher: &Launcher, local: &[usize]) {
    if opts.no_spawn {
        let prefix = transport::prefix_for(run_id, opts.domain.as_deref());
        eprintln!(
            "run {run_id} (iceoryx2 prefix {prefix}): waiting for its processes; start each of them (any order):"
        );
        eprintln!("  {}", launcher.command_line(Role::Monitor));
        for &k in local {
            eprintln!("  {}", launcher.command_line(Role::Agent(k)));
        }
    }
    if !opts.remote.is_empty() {
        eprintln!(
            "run {run_id}: waiting for the agents on other hosts; on each, with `lbcs-world link` running there:"
        );
        for &k in &opts.remote {
            eprintln!("  {}", launcher.remote_command_line(k));
        }
    }
}

/// Starts the monitor and the local agents; if one cannot start, stops those that did.
fn spawn_everyone(
    ports: &mut WorldPorts,
    children: &mut Children,
    launcher: &Launcher,
    local: &[usize],
) -> Result<(), Failure> {
    let spawned = (|| {
        launcher.start(children, Role::Monitor, false)?;
        for role in launcher.agent_roles(local) {
            launcher.start(children, role, false)?;
        }
        Ok::<(), Failure>(())
    })();
    if let Err(f) = spawned {
        ports.clock.phase = Phase::Stop as u32;
        ports.clock.stop_reason = StopReason::Faulted as u32;
        let _ = ports.publish_clock();
        children.stop_ladder();
        return Err(f);
    }
    Ok(())
}

/// The stop command (repeated across hosts), then the stop ladder; processes started by
/// hand get the grace period to write their files.
fn stop_everyone(
    ports: &mut WorldPorts,
    children: &mut Children,
    ending: &Ending,
    no_spawn: bool,
) -> Result<(), Failure> {
    ports.clock.phase = Phase::Stop as u32;
    ports.clock.stop_reason = ending.reason as u32;
    ports.publish_clock()?;
    if ports.node.is_spread_over_hosts() {
        // The stop must reach the other hosts, and a link relays only what is sent while
        // both ends are bridged: say it a few more times.
        let until = Instant::now() + STOP_REPEAT;
        while Instant::now() < until {
            let _ = ports.node.node().wait(lbcs::join::ANNOUNCE_PERIOD);
            ports.publish_clock()?;
        }
    }
    children.stop_ladder();
    if no_spawn {
        // Processes started by hand: give them the grace period to write their files.
        let until = Instant::now() + STOP_GRACE;
        while ports.node.domain().node_alive(transport::MONITOR_NODE) && Instant::now() < until {
            let _ = ports.node.node().wait(Duration::from_millis(10));
        }
    }
    Ok(())
}

/// The monitor's summary (or one saying why there is none), printed; the exit code.
fn finish(
    r: &Resolved,
    out: &Path,
    summary_path: &Path,
    ending: &Ending,
    started: Instant,
    json: bool,
) -> CommandResult {
    let summary = match std::fs::read_to_string(summary_path)
        .ok()
        .and_then(|t| serde_json::from_str::<Summary>(&t).ok())
    {
        Some(s) => s,
        None => {
            let s = Summary::without_logs(
                "run",
                r,
                if ending.reason == StopReason::Interrupted {
                    Verdict::Interrupted
                } else {
                    Verdict::Faulted
                },
                &format!("{} (the monitor wrote no summary)", ending.message),
                started.elapsed().as_secs_f64(),
            );
            write_json(summary_path, &s)?;
            s
        }
    };
    if !ending.message.is_empty() && ending.reason != StopReason::Finished {
        eprintln!("{}", ending.message);
    }
    crate::report::print_summary(&summary, out, json);
    Ok(match ending.reason {
        StopReason::Interrupted => exit::INTERRUPTED,
        StopReason::Faulted => exit::RUNTIME_FAULT,
        StopReason::Finished | StopReason::Aborted => summary.verdict.exit_code(),
    })
}
