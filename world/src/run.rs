//! `lbcs-world run`: the distributed run. The world creates the run's iceoryx2 domain and
//! services, spawns the monitor and one agent per swarm in their own process group, lets the
//! agents run up to a horizon `window` rounds ahead of what the monitor has logged, and stops
//! everyone with the stop ladder at the end, on a fault or on Ctrl-C.
//!
//! The world is not on the critical path of a round: agents wake each other directly; the
//! world only moves the horizon when the monitor reports progress.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use lbcs::doorbell;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::fault::{AgentFault, FaultTarget};
use lbcs::integrate::{self, Integrator};
use lbcs::rundir::files::{EVENTS_JSONL, META_JSON, SUMMARY_JSON};
use lbcs::rundir::{Meta, Summary, Verdict, write_json};
use lbcs::scenario::{Resolved, RestartPolicy};
use lbcs::transport::{self, Participant, StateQos, Svc, Wake, Wakeups};
use serde_json::json;

use crate::faults;
use crate::placement::Placement;
use lbcs::protocol::{
    Clock, Individual, LAYOUT_HASH, PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Phase,
    Progress, StateHeader, StopReason, TrialHeader,
};

/// Time the children get to exit by themselves after the stop command.
const STOP_GRACE: Duration = Duration::from_secs(2);
/// How long a world of a run spread over hosts repeats its stop command.
const STOP_REPEAT: Duration = Duration::from_millis(500);
/// A run spread over hosts starts this long after the last process announced itself: the
/// links then have had time to bridge every service (they discover new ones every 100 ms),
/// so that no start sample is sent before the other hosts subscribe to it.
const SPREAD_SETTLE: Duration = Duration::from_millis(300);
/// Time between SIGTERM and SIGKILL on the stop ladder.
const TERM_GRACE: Duration = Duration::from_secs(1);
/// The world's own wake-up period when nothing happens: child reaping and the progress bar.
const IDLE_PERIOD: Duration = Duration::from_millis(100);
const BAR_PERIOD: Duration = Duration::from_millis(100);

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
    /// Extra arguments for every spawned agent (`lbcs-world bench`: the null controller;
    /// the placement's CPU slot).
    pub agent_args: Vec<String>,
    /// Where the spawned agents run, resolved (see `crate::placement`); `meta.json` records it.
    pub placement: Placement,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Monitor,
    Agent(usize),
}

#[derive(Debug)]
struct ChildProc {
    role: Role,
    label: String,
    child: Child,
    status: Option<ExitStatus>,
}

fn describe_status(s: ExitStatus) -> String {
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(sig)) => format!("was killed by signal {sig} ({})", signal_name(sig)),
        _ => "ended".into(),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        _ => "signal",
    }
}

/// The children of this world, in one process group.
#[derive(Debug, Default)]
pub struct Children {
    procs: Vec<ChildProc>,
    pgid: Option<i32>,
    /// The run's doorbell page, handed to every child (see lbcs::doorbell).
    doorbells_fd: Option<i32>,
    /// Children reaped but not yet handed to the caller, oldest first.
    unreported: std::collections::VecDeque<Exit>,
}

/// A child that exited: its role, label, pid and status.
type Exit = (Role, String, u32, ExitStatus);

impl Children {
    fn spawn(
        &mut self,
        role: Role,
        label: String,
        program: &Path,
        args: &[String],
    ) -> Result<(), Failure> {
        let mut cmd = Command::new(program);
        cmd.args(args);
        cmd.process_group(self.pgid.unwrap_or(0));
        let parent = std::process::id() as i32;
        let bells = self.doorbells_fd;
        match bells {
            Some(_) => cmd.env(doorbell::ENV, doorbell::INHERITED_FD.to_string()),
            None => cmd.env_remove(doorbell::ENV),
        };
        // SAFETY: only async-signal-safe calls (prctl, getppid, _exit, dup2) run between fork
        // and exec.
        unsafe {
            cmd.pre_exec(move || {
                // Orphan guard: the kernel kills the child when the world dies, however it dies.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                if libc::getppid() != parent {
                    libc::_exit(exit::RUNTIME_FAULT);
                }
                // dup2 clears close-on-exec on the copy: the child inherits the page.
                if let Some(fd) = bells
                    && libc::dup2(fd, doorbell::INHERITED_FD) < 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = match cmd.spawn() {
            // Every process of the group has exited and was reaped (several lost at once),
            // so the group is gone: this child leads a new one.
            Err(e) if e.raw_os_error() == Some(libc::EPERM) && self.pgid.is_some() => {
                self.pgid = None;
                cmd.process_group(0).spawn()
            }
            spawned => spawned,
        }
        .map_err(|e| {
            Failure::runtime(format!(
                "cannot start {label} (`{}`): {e}",
                program.display()
            ))
        })?;
        if self.pgid.is_none() {
            self.pgid = Some(child.id() as i32);
        }
        tracing::debug!("started {label}, pid {}", child.id());
        self.procs.push(ChildProc {
            role,
            label,
            child,
            status: None,
        });
        Ok(())
    }

    /// Reaps children that exited; returns the earliest one reaped and not returned before.
    /// Two children can exit between two calls (both agents killed in one step): the others
    /// wait their turn in `unreported` (see [`Children::has_unreported`]).
    fn poll(&mut self) -> Option<Exit> {
        for p in &mut self.procs {
            if p.status.is_none()
                && let Ok(Some(s)) = p.child.try_wait()
            {
                p.status = Some(s);
                self.unreported
                    .push_back((p.role, p.label.clone(), p.child.id(), s));
            }
        }
        self.unreported.pop_front()
    }

    /// Whether a reaped child waits to be returned by [`Children::poll`]: its SIGCHLD has
    /// been drained already, so nothing else would wake the caller for it.
    fn has_unreported(&self) -> bool {
        !self.unreported.is_empty()
    }

    /// Pid of the running incarnation of `role`.
    pub fn pid_of(&self, role: Role) -> Option<u32> {
        self.procs
            .iter()
            .rev()
            .find(|p| p.role == role && p.status.is_none())
            .map(|p| p.child.id())
    }

    fn all_exited(&mut self) -> bool {
        self.poll();
        self.procs.iter().all(|p| p.status.is_some())
    }

    fn signal_all(&self, sig: i32) {
        if let Some(pgid) = self.pgid {
            // SAFETY: killpg has no memory-safety preconditions.
            unsafe {
                libc::killpg(pgid, sig);
            }
        }
    }

    /// Waits up to `limit` for every child to exit (children exit within milliseconds of the
    /// stop command, so a short poll of waitpid is all this needs).
    fn wait_all(&mut self, limit: Duration) -> bool {
        let until = Instant::now() + limit;
        while !self.all_exited() {
            if Instant::now() >= until {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        true
    }

    /// The stop ladder after the stop command: grace → SIGTERM → grace → SIGKILL; reaps all.
    fn stop_ladder(&mut self) {
        if self.wait_all(STOP_GRACE) {
            return;
        }
        tracing::warn!(
            "children still running {} s after the stop command: SIGTERM",
            STOP_GRACE.as_secs()
        );
        self.signal_all(libc::SIGTERM);
        if self.wait_all(TERM_GRACE) {
            return;
        }
        tracing::warn!("children still running after SIGTERM: SIGKILL");
        self.signal_all(libc::SIGKILL);
        self.wait_all(Duration::from_secs(5));
    }
}

struct Domain {
    node: Participant,
    clock_pub: iceoryx2::port::publisher::Publisher<Svc, Clock, ()>,
    scenario_pub: iceoryx2::port::publisher::Publisher<Svc, [u8], ()>,
    progress_sub: iceoryx2::port::subscriber::Subscriber<Svc, Progress, ()>,
    state_subs: Vec<iceoryx2::port::subscriber::Subscriber<Svc, [Individual], StateHeader>>,
    states: Vec<transport::StateService>,
    /// The latest samples of every swarm, taken from `state_subs` only when an agent is lost
    /// or stalls, for its successor (see [`Domain::hand_over`]).
    recent: Vec<std::collections::VecDeque<(StateHeader, Vec<Individual>)>>,
    history: usize,
    recovery_pubs: Vec<iceoryx2::port::publisher::Publisher<Svc, [Individual], StateHeader>>,
    _recovery: Vec<transport::StateService>,
    /// dopri5: every swarm's trial checkpoints, handed over like the states.
    trials: Vec<TrialLink>,
    progress_service: transport::ProgressService,
    wake: Vec<transport::Notifier>,
    _services: Vec<transport::EventService>,
    _clock_service: transport::ClockService,
    _scenario_service: transport::ScenarioService,
    clock: Clock,
    /// The scenario as published, and when the clock was last sent: a run spread over hosts
    /// gets them again (no history crosses a link; the clock doubles as the heartbeat).
    scenario_text: String,
    clock_sent: Instant,
}

/// The world's side of a dopri5 agent's trial checkpoints: it follows them (its buffer holds
/// the latest [`transport::TRIAL_HISTORY`]) and republishes them for a successor.
struct TrialLink {
    sub: transport::TrialSubscriber,
    recent: std::collections::VecDeque<(TrialHeader, Vec<Individual>)>,
    recovery_pub: transport::TrialPublisher,
    _services: [transport::TrialService; 2],
}

impl TrialLink {
    fn new(node: &Participant, k: usize, qos: StateQos, n: usize) -> Result<Self, Failure> {
        let svc = node.trial_service(k, qos)?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(transport::TRIAL_HISTORY)
            .create()
            .map_err(|e| {
                Failure::runtime(format!("cannot follow the trials of swarm {k}: {e:?}"))
            })?;
        let recovery = node.trial_recovery_service(k, qos)?;
        let recovery_pub = recovery
            .publisher_builder()
            .initial_max_slice_len(n)
            .create()
            .map_err(|e| {
                Failure::runtime(format!("cannot create trial recovery for swarm {k}: {e:?}"))
            })?;
        Ok(TrialLink {
            sub,
            recent: Default::default(),
            recovery_pub,
            _services: [svc, recovery],
        })
    }

    fn stash(&mut self) {
        transport::drain_into(&self.sub, &mut self.recent, transport::TRIAL_HISTORY);
    }

    fn hand_over(&mut self, k: usize) -> Result<(), Failure> {
        self.stash();
        for (header, payload) in &self.recent {
            transport::send_copy(
                &self.recovery_pub,
                header,
                payload,
                &format!("the trials of swarm {k}"),
            )?;
        }
        Ok(())
    }
}

impl Domain {
    fn publish_clock(&mut self) -> Result<(), Failure> {
        self.send_clock()?;
        for n in &self.wake {
            n.notify();
        }
        Ok(())
    }

    /// Sends the clock without waking anyone: the heartbeat of a run spread over hosts.
    fn send_clock(&mut self) -> Result<(), Failure> {
        self.clock.seq += 1;
        self.clock_sent = Instant::now();
        self.clock_pub
            .send_copy(self.clock)
            .map_err(|e| Failure::runtime(format!("cannot publish the clock: {e:?}")))?;
        Ok(())
    }

    fn publish_scenario(&self) -> Result<(), Failure> {
        publish_scenario(&self.scenario_pub, &self.scenario_text)
    }

    /// Publishes a moved horizon and wakes the agents, which may sleep on the old one; the
    /// monitor never waits for the horizon, so it is left alone (waking it would put the world
    /// on its path for nothing).
    fn publish_horizon(&mut self, swarms: usize) -> Result<(), Failure> {
        self.send_clock()?;
        for n in &self.wake[..swarms] {
            n.notify();
        }
        Ok(())
    }

    fn latest_progress(&self, into: &mut Option<Progress>) -> Result<(), Failure> {
        while let Some(p) = self
            .progress_sub
            .receive()
            .map_err(|e| Failure::runtime(format!("cannot read the monitor's progress: {e:?}")))?
        {
            *into = Some(*p.payload());
        }
        Ok(())
    }

    /// Moves what the world's subscription to swarm k holds (its latest `history` samples,
    /// queued in shared memory) into `recent`. Samples of a dead agent stay readable here:
    /// the world mapped them while the agent lived.
    fn stash_recent(&mut self, k: usize) {
        if let Some(trials) = self.trials.get_mut(k) {
            trials.stash();
        }
        transport::drain_into(&self.state_subs[k], &mut self.recent[k], self.history);
    }

    /// Latest round each agent has published.
    fn agent_rounds(&mut self) -> Vec<Option<u64>> {
        (0..self.recent.len())
            .map(|k| {
                self.stash_recent(k);
                self.recent[k].back().map(|(h, _)| h.round)
            })
            .collect()
    }

    /// Publishes swarm k's latest samples on `lbcs/swarm/<k>/recovery`, whose history a
    /// restarted agent reads to rebuild its step exactly.
    fn hand_over(&mut self, k: usize) -> Result<(), Failure> {
        self.stash_recent(k);
        if let Some(trials) = self.trials.get_mut(k) {
            trials.hand_over(k)?;
        }
        for (header, payload) in &self.recent[k] {
            transport::send_copy(
                &self.recovery_pubs[k],
                header,
                payload,
                &format!("the hand-over of swarm {k}"),
            )?;
        }
        Ok(())
    }

    /// Every agent and the monitor create their subscriptions before their publisher, so a
    /// publisher on every state service and on the progress service means no start sample can
    /// be missed. The subscriber count alone would not do: watchers subscribe too.
    fn everyone_connected(&self, swarms: usize) -> bool {
        let states_ok = self.states.iter().all(|s| {
            let d = s.dynamic_config();
            d.number_of_publishers() == 1 && d.number_of_subscribers() > swarms
        });
        states_ok
            && self
                .progress_service
                .dynamic_config()
                .number_of_publishers()
                == 1
    }
}

fn publish_scenario(
    publisher: &iceoryx2::port::publisher::Publisher<Svc, [u8], ()>,
    text: &str,
) -> Result<(), Failure> {
    publisher
        .loan_slice_uninit(text.len())
        .map_err(|e| Failure::runtime(format!("cannot loan the scenario sample: {e:?}")))?
        .write_from_slice(text.as_bytes())
        .send()
        .map_err(|e| Failure::runtime(format!("cannot publish the scenario: {e:?}")))?;
    Ok(())
}

fn create_domain(
    r: &Resolved,
    domain: &transport::Domain,
) -> Result<(Domain, transport::Inbox), Failure> {
    let run_id = domain.run_id();
    domain.cleanup_dead_nodes();
    if domain.node_alive(transport::WORLD_NODE) {
        return Err(Failure::bad_input(format!(
            "error: flag `--run-id`: run `{run_id}` is already in progress\n  fix: choose another run id, or leave it out to get a fresh one"
        )));
    }
    let node = Participant::new(domain, transport::WORLD_NODE)?;
    let swarms = r.model.swarm_count();
    let qos = StateQos::of(r);
    let text = r.to_toml();
    let scenario_service = node.create_scenario_service()?;
    let scenario_pub = scenario_service
        .publisher_builder()
        .initial_max_slice_len(text.len())
        .create()
        .map_err(|e| Failure::runtime(format!("cannot publish the scenario: {e:?}")))?;
    publish_scenario(&scenario_pub, &text)?;
    let clock_service = node.clock_service()?;
    let clock_pub = clock_service
        .publisher_builder()
        .create()
        .map_err(|e| Failure::runtime(format!("cannot publish the clock: {e:?}")))?;
    let progress_service = node.progress_service()?;
    let progress_sub = progress_service
        .subscriber_builder()
        .create()
        .map_err(|e| Failure::runtime(format!("cannot follow the monitor: {e:?}")))?;
    let mut states = Vec::new();
    let mut state_subs = Vec::new();
    let mut recovery = Vec::new();
    let mut recovery_pubs = Vec::new();
    for k in 0..swarms {
        let s = node.state_service(k, qos)?;
        state_subs.push(
            s.subscriber_builder()
                .buffer_size(qos.history())
                .create()
                .map_err(|e| Failure::runtime(format!("cannot follow swarm {k}: {e:?}")))?,
        );
        states.push(s);
        let rs = node.recovery_service(k, qos)?;
        recovery_pubs.push(
            rs.publisher_builder()
                .initial_max_slice_len(r.start[k].len())
                .create()
                .map_err(|e| {
                    Failure::runtime(format!("cannot create recovery for swarm {k}: {e:?}"))
                })?,
        );
        recovery.push(rs);
    }
    let world_events = node.event_service(transport::names::WORLD_EVENTS)?;
    let inbox = node.inbox(&world_events, transport::Bell::None)?;
    let mut services = vec![world_events];
    let mut wake = Vec::new();
    let mut inboxes: Vec<(String, transport::Bell)> = (0..swarms)
        .map(|k| (transport::names::agent_events(k), transport::Bell::Agent(k)))
        .collect();
    inboxes.push((
        transport::names::MONITOR_EVENTS.to_string(),
        transport::Bell::Monitor,
    ));
    for (name, bell) in inboxes {
        let svc = node.event_service(&name)?;
        wake.push(node.notifier(&svc, bell)?);
        services.push(svc);
    }
    let method = r.scenario.time.integrator;
    let trials = if method == Integrator::Dopri5 {
        (0..swarms)
            .map(|k| TrialLink::new(&node, k, qos, r.start[k].len()))
            .collect::<Result<_, _>>()?
    } else {
        Vec::new()
    };
    // An adaptive run's length is known only when its last step is accepted; the monitor
    // says so then.
    let final_round = match method {
        Integrator::Dopri5 => u64::MAX,
        _ => r.fixed_steps() * integrate::rounds_per_step(method),
    };
    let clock = Clock {
        layout_hash: LAYOUT_HASH,
        seq: 0,
        horizon: 0,
        final_round,
        started_unix_ns: SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
        phase: Phase::Joining as u32,
        stop_reason: 0,
        world_pid: std::process::id(),
        restarts: 0,
        faults: 0,
        window: r.scenario.lockstep.window as u32,
    };
    let mut domain = Domain {
        node,
        clock_pub,
        scenario_pub,
        progress_sub,
        state_subs,
        states,
        recent: vec![Default::default(); swarms],
        history: qos.history(),
        recovery_pubs,
        _recovery: recovery,
        trials,
        progress_service,
        wake,
        _services: services,
        _clock_service: clock_service,
        _scenario_service: scenario_service,
        clock,
        scenario_text: text,
        clock_sent: Instant::now(),
    };
    domain.publish_clock()?;
    Ok((domain, inbox))
}

/// How to start (and restart) each of the run's processes.
struct Launcher {
    monitor_bin: PathBuf,
    agent_bin: PathBuf,
    monitor_args: Vec<String>,
    agent_args: Vec<Vec<String>>,
    names: Vec<String>,
    run_id: String,
    /// Faults an agent carries out itself (`--fault` of lbcs-agent), by swarm. Only the first
    /// incarnation gets them: a restarted agent must redo its predecessor's work unharmed.
    agent_faults: Vec<Vec<String>>,
}

impl Launcher {
    /// `extra_agent_args` are appended to every agent's command line, `{k}` replaced by the
    /// swarm index (the bench's hidden agent flags).
    fn new(r: &Resolved, run_id: &str, out: &Path, opts: &RunOptions) -> Self {
        let extra_agent_args = &opts.agent_args;
        let domain_args: Vec<String> = match &opts.domain {
            Some(d) => vec!["--domain".into(), d.clone()],
            None => Vec::new(),
        };
        let swarms = r.model.swarm_count();
        let mut agent_faults = vec![Vec::new(); swarms];
        for f in &r.scenario.fault {
            if let (Some(FaultTarget::Agent(k)), true) =
                (r.fault_target(f), faults::in_agent(f.action))
            {
                agent_faults[k].push(AgentFault::flag(f));
            }
        }
        Launcher {
            monitor_bin: sibling_binary("lbcs-monitor"),
            agent_bin: sibling_binary("lbcs-agent"),
            monitor_args: [
                "--run".to_string(),
                run_id.to_string(),
                "--out".into(),
                out.display().to_string(),
            ]
            .into_iter()
            .chain(domain_args.iter().cloned())
            .collect(),
            agent_args: (0..swarms)
                .map(|k| {
                    let mut args = vec![
                        "--run".to_string(),
                        run_id.to_string(),
                        "--swarm".into(),
                        r.scenario.swarm[k].name.clone(),
                    ];
                    args.extend(domain_args.iter().cloned());
                    args.extend(
                        extra_agent_args
                            .iter()
                            .map(|a| a.replace("{k}", &k.to_string())),
                    );
                    args
                })
                .collect(),
            names: r.scenario.swarm.iter().map(|s| s.name.clone()).collect(),
            run_id: run_id.to_string(),
            agent_faults,
        }
    }

    /// What to start on another host for swarm k's agent (it joins or takes over alike).
    fn remote_command_line(&self, k: usize) -> String {
        format!(
            "lbcs-agent --run {} --swarm {} --domain <that host's domain>",
            self.run_id, self.names[k]
        )
    }

    fn label(&self, role: Role) -> String {
        match role {
            Role::Monitor => "the monitor".into(),
            Role::Agent(k) => format!("agent `{}`", self.names[k]),
        }
    }

    fn program_and_args(&self, role: Role) -> (&Path, &[String]) {
        match role {
            Role::Monitor => (&self.monitor_bin, &self.monitor_args),
            Role::Agent(k) => (&self.agent_bin, &self.agent_args[k]),
        }
    }

    /// What a user types to start `role` by hand (`--no-spawn`).
    fn command_line(&self, role: Role) -> String {
        let (program, args) = self.program_and_args(role);
        format!("{} {}", program.display(), args.join(" "))
    }

    /// Starts `role`; `resume` makes it rejoin a run in progress from shared memory.
    fn start(&self, children: &mut Children, role: Role, resume: bool) -> Result<(), Failure> {
        let (program, args) = self.program_and_args(role);
        let mut args = args.to_vec();
        // Spawned children report only warnings and errors: the world speaks for the run.
        args.push("-q".into());
        if resume {
            args.push("--resume".into());
        } else if let Role::Agent(k) = role {
            for f in &self.agent_faults[k] {
                args.extend(["--fault".to_string(), f.clone()]);
            }
        }
        children.spawn(role, self.label(role), program, &args)
    }
}

fn append_events(path: &Path, events: &[serde_json::Value]) -> Result<(), Failure> {
    use std::io::Write;
    if events.is_empty() {
        return Ok(());
    }
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| lbcs::error::io_failure("open", path, e))?;
    for ev in events {
        writeln!(f, "{ev}").map_err(|e| lbcs::error::io_failure("write", path, e))?;
    }
    Ok(())
}

pub(crate) fn sibling_binary(name: &str) -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join(name)))
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from(name))
}

/// Milliseconds since this world started: the time of its events in `events.jsonl`.
pub fn wall_ms() -> f64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    (START.get_or_init(Instant::now).elapsed().as_secs_f64() * 1e3).round()
}

/// How the world decided to end the run.
#[derive(Debug, Clone)]
struct Ending {
    reason: StopReason,
    message: String,
}

pub fn run(r: &Resolved, opts: &RunOptions, json: bool) -> CommandResult {
    faults::check(r)?;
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
    lbcs::cli::private_files();
    wall_ms();
    let run_id = match &opts.run_id {
        Some(id) => id.clone(),
        None => format!(
            "{}-{}-{:x}",
            r.scenario.name,
            lbcs::rundir::utc_timestamp(SystemTime::now(), false),
            std::process::id()
        ),
    };
    let out = &opts.out;
    std::fs::create_dir_all(out)
        .map_err(|e| lbcs::error::io_failure("create directory", out, e))?;
    // A stale summary from an earlier run in the same place must not be taken for this one.
    let summary_path = out.join(SUMMARY_JSON);
    let _ = std::fs::remove_file(&summary_path);
    let prefix = transport::prefix_for(&run_id, opts.domain.as_deref());
    let domain = transport::Domain::new(&run_id, opts.domain.as_deref())?;
    // One host and every process spawned here: they share a doorbell page, handed to each
    // child (see lbcs::doorbell).
    let wakeups = match !opts.doorbells
        || opts.no_spawn
        || domain.is_spread_over_hosts()
        || !opts.remote.is_empty()
    {
        true => Wakeups::Events,
        false => Wakeups::fresh_doorbells()?,
    };
    let bells_fd = wakeups.doorbells().map(doorbell::Doorbells::fd);
    let domain = domain.with_wakeups(wakeups);
    let meta = Meta {
        iceoryx2_prefix: Some(prefix.clone()),
        wake_ups: Some(
            match bells_fd {
                Some(_) => "doorbells",
                None => "iceoryx2 events",
            }
            .into(),
        ),
        placement: Some(opts.placement.name()),
        ..Meta::new(&run_id, "run", r)
    };
    write_json(&out.join(META_JSON), &meta)?;

    let started = Instant::now();
    let (mut domain, inbox) = create_domain(r, &domain)?;
    let swarms = r.model.swarm_count();
    // Lets `lbcs-monitor watch` find the run; a run it cannot list still runs.
    let _listed = lbcs::runs::register(&lbcs::runs::RunEntry {
        run_id: run_id.clone(),
        world_pid: std::process::id(),
        scenario: r.scenario.name.clone(),
        swarms,
        individuals: r.start.iter().map(|p| p.len()).sum(),
        started: lbcs::rundir::utc_timestamp(SystemTime::now(), true),
        out: std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf()),
    })
    .inspect_err(|f| tracing::warn!("{}", f.message))
    .ok();
    let launcher = Launcher::new(r, &run_id, out, opts);
    let mut children = Children {
        doorbells_fd: bells_fd,
        ..Children::default()
    };
    let local: Vec<usize> = (0..swarms).filter(|k| !opts.remote.contains(k)).collect();
    if opts.no_spawn {
        eprintln!(
            "run {run_id} (iceoryx2 prefix {prefix}): waiting for its processes; start each of them (any order):"
        );
        eprintln!("  {}", launcher.command_line(Role::Monitor));
        for &k in &local {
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
    if !opts.no_spawn {
        let spawned = (|| {
            launcher.start(&mut children, Role::Monitor, false)?;
            for &k in &local {
                launcher.start(&mut children, Role::Agent(k), false)?;
            }
            Ok::<(), Failure>(())
        })();
        if let Err(f) = spawned {
            domain.clock.phase = Phase::Stop as u32;
            domain.clock.stop_reason = StopReason::Faulted as u32;
            let _ = domain.publish_clock();
            children.stop_ladder();
            return Err(f);
        }
    }
    tracing::info!(
        "run {run_id}: {swarms} agents and a monitor, results in {}",
        out.display()
    );

    let mut events = Vec::new();
    let ending = supervise(
        r,
        opts,
        &mut domain,
        &inbox,
        &mut children,
        &launcher,
        &mut events,
        started,
    )
    .unwrap_or_else(|f| Ending {
        reason: StopReason::Faulted,
        message: f.message,
    });
    domain.clock.phase = Phase::Stop as u32;
    domain.clock.stop_reason = ending.reason as u32;
    domain.publish_clock()?;
    if domain.node.is_spread_over_hosts() {
        // The stop must reach the other hosts, and a link relays only what is sent while
        // both ends are bridged: say it a few more times.
        let until = Instant::now() + STOP_REPEAT;
        while Instant::now() < until {
            let _ = domain.node.node().wait(lbcs::join::ANNOUNCE_PERIOD);
            domain.publish_clock()?;
        }
    }
    children.stop_ladder();
    if opts.no_spawn {
        // Processes started by hand: give them the grace period to write their files.
        let until = Instant::now() + STOP_GRACE;
        while domain.node.domain().node_alive(transport::MONITOR_NODE) && Instant::now() < until {
            let _ = domain.node.node().wait(Duration::from_millis(10));
        }
    }
    let run_domain = domain.node.domain().clone();
    drop(inbox);
    drop(domain);
    run_domain.cleanup_dead_nodes();
    // The monitor owns events.jsonl while the run goes; the world's own events (faults,
    // losses, restarts) go after it, once every child has exited.
    append_events(&out.join(EVENTS_JSONL), &events)?;

    let summary = match std::fs::read_to_string(&summary_path)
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
            write_json(&summary_path, &s)?;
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

/// Progress in simulated time (per mille of t_end), which every integrator has.
fn progress_bar() -> ProgressBar {
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg} [{bar:30}] {percent}% ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    r: &Resolved,
    opts: &RunOptions,
    d: &mut Domain,
    inbox: &transport::Inbox,
    children: &mut Children,
    launcher: &Launcher,
    events: &mut Vec<serde_json::Value>,
    started: Instant,
) -> Result<Ending, Failure> {
    let sup = &r.scenario.supervision;
    let swarms = r.model.swarm_count();
    let window = r.scenario.lockstep.window;
    let final_round = d.clock.final_round;
    let per = integrate::rounds_per_step(r.scenario.time.integrator);
    let guard = inbox.attach()?;
    let exits = crate::child_exits::watch()?;
    let _exits_guard = inbox.attach_fd(&exits)?;
    let interrupted = || Ending {
        reason: StopReason::Interrupted,
        message: "interrupted: stopping the run".into(),
    };
    let lost =
        |role: Role, label: &str, pid: u32, status: ExitStatus, progress: &Option<Progress>| {
            let step = progress.map_or(0, |p| p.step);
            let which = match role {
                Role::Monitor => "the monitor".to_string(),
                Role::Agent(_) => label.to_string(),
            };
            Ending {
                reason: StopReason::Faulted,
                message: format!(
                    "error: {which} (pid {pid}) {} near step {step}",
                    describe_status(status)
                ),
            }
        };

    // Joining: everyone connects; then the world says go.
    let startup = Duration::from_millis(sup.startup_timeout_ms);
    let join_deadline = Instant::now() + startup;
    let mut progress: Option<Progress> = None;
    let spread = d.node.is_spread_over_hosts();
    // A run spread over hosts: who announced itself, and since when everyone has.
    let mut announced = vec![false; swarms];
    let mut ready_since: Option<Instant> = None;
    let mut resent = Instant::now();
    loop {
        let _ = d.scenario_pub.update_connections();
        let _ = d.clock_pub.update_connections();
        d.latest_progress(&mut progress)?;
        let monitor_ready = progress.is_some_and(|p| p.flags & PROGRESS_READY != 0);
        if spread {
            for k in inbox.take_announced() {
                if let Some(a) = announced.get_mut(k) {
                    *a = true;
                }
            }
            // The ports of processes in other domains cannot be counted from here; their
            // announcements stand in, and no history crosses a link: repeat the scenario
            // and the clock for those still joining.
            if monitor_ready && announced.iter().all(|&a| a) {
                let since = *ready_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= SPREAD_SETTLE {
                    break;
                }
            }
            if resent.elapsed() >= lbcs::join::ANNOUNCE_PERIOD * 2 {
                resent = Instant::now();
                d.publish_scenario()?;
                d.send_clock()?;
            }
        } else if monitor_ready && d.everyone_connected(swarms) {
            break;
        }
        if let Some((role, label, pid, status)) = children.poll() {
            let mut e = lost(role, &label, pid, status, &None);
            e.message = format!(
                "error: {label} (pid {pid}) {} while joining the run",
                describe_status(status)
            );
            return Ok(e);
        }
        // Processes started by hand (here or on other hosts) take as long as they take.
        if !opts.no_spawn && opts.remote.is_empty() && Instant::now() >= join_deadline {
            return Ok(Ending {
                reason: StopReason::Faulted,
                message: format!(
                    "error: the run's processes did not all connect within startup_timeout_ms = {}",
                    sup.startup_timeout_ms
                ),
            });
        }
        // Joiners notify the world; the re-notify below delivers the clock history to them.
        if inbox.wait(&guard, Duration::from_millis(20))? == Wake::Terminate {
            return Ok(interrupted());
        }
        for n in &d.wake {
            n.notify();
        }
    }

    d.clock.phase = Phase::Running as u32;
    d.clock.horizon = (window - 1).min(final_round);
    d.publish_clock()?;
    let bar = progress_bar();
    let t_end = r.scenario.time.t_end;
    let stall = Duration::from_millis(sup.stall_timeout_ms);
    let mut last_next = 0u64;
    let mut last_change = Instant::now();
    let run_started = Instant::now();
    let mut plan = faults::Plan::new(r);
    let mut restarts_of: std::collections::HashMap<Role, u32> = Default::default();
    // Processes the world killed itself (stalled ones): their loss is expected.
    let mut killed_by_world: Vec<u32> = Vec::new();
    let mut bar_drawn = Instant::now();
    let mut reaped = Instant::now();
    // Across hosts: hand-overs that a successor has not taken yet.
    let mut hand_overs: Vec<PendingHandOver> = Vec::new();
    let ending = 'supervise: loop {
        let timeout = match children.has_unreported() {
            true => Duration::ZERO,
            false => plan.next_wait(IDLE_PERIOD),
        };
        let wake = inbox.wait(&guard, timeout)?;
        if wake == Wake::Terminate {
            break interrupted();
        }
        // A watcher that joins mid-run gets the scenario and clock history from this.
        let _ = d.scenario_pub.update_connections();
        let _ = d.clock_pub.update_connections();
        for p in &d.recovery_pubs {
            let _ = p.update_connections();
        }
        // Connect to every (new) agent's data segment while it lives: its queued samples then
        // stay readable after it exits, also when it exits cleanly and removes the segment.
        for sub in &d.state_subs {
            let _ = sub.update_connections();
        }
        for t in &d.trials {
            let _ = t.sub.update_connections();
            let _ = t.recovery_pub.update_connections();
        }
        d.latest_progress(&mut progress)?;
        if spread && d.clock_sent.elapsed() >= lbcs::join::HEARTBEAT_PERIOD {
            d.send_clock()?;
        }
        let step = progress.map_or(0, |p| p.step);
        let next_round = progress.map_or(0, |p| p.next_round);
        if plan.due(step, next_round, children, events, &mut d.clock.faults) {
            d.publish_clock()?;
        }
        plan.resume_stopped(events);
        let mut i = 0;
        while i < hand_overs.len() {
            let h = &mut hand_overs[i];
            match h.follow(d) {
                HandOverState::Pending => {
                    h.resend_when_due(d)?;
                    i += 1;
                    continue;
                }
                HandOverState::Taken(first) if h.remote_deadline.is_some() => {
                    // The world restarted nothing itself: the successor's arrival is the restart.
                    d.clock.restarts += 1;
                    d.publish_clock()?;
                    let label = launcher.label(Role::Agent(h.k));
                    events.push(json!({
                        "wall_ms": crate::run::wall_ms(), "kind": "restart", "process": label,
                        "old_pid": h.predecessor, "pid": first.pid, "step": step, "restart": h.restart,
                        "resume_round": first.round.saturating_sub(1), "restart_ms": h.since.elapsed().as_secs_f64() * 1e3,
                        "remote": true,
                    }));
                    tracing::warn!("{label} took over on another host as pid {}", first.pid);
                }
                HandOverState::Taken(_) => {}
                HandOverState::CameBack(state) => {
                    let label = launcher.label(Role::Agent(h.k));
                    events.push(json!({
                        "wall_ms": crate::run::wall_ms(), "kind": "stall_ended", "process": label,
                        "pid": state.pid, "step": step, "round": state.round, "remote": true,
                    }));
                    tracing::warn!("{label} (pid {}) goes on by itself", state.pid);
                }
                HandOverState::GaveUp => {
                    break 'supervise Ending {
                        reason: StopReason::Faulted,
                        message: format!(
                            "error: no successor of {} (pid {} on another host) took over within startup_timeout_ms = {}, so the run stops\n  fix: start `{}` on that host in time (a supervisor there can), or raise startup_timeout_ms",
                            launcher.label(Role::Agent(h.k)),
                            h.predecessor
                                .map_or_else(|| "unknown".to_string(), |p| p.to_string()),
                            sup.startup_timeout_ms,
                            launcher.remote_command_line(h.k)
                        ),
                    };
                }
            }
            last_change = Instant::now();
            hand_overs.swap_remove(i);
        }
        let awaiting_remote = hand_overs.iter().any(|h| h.remote_deadline.is_some());
        if let Some(p) = progress {
            if p.flags & PROGRESS_ABORT != 0 {
                break Ending {
                    reason: StopReason::Aborted,
                    message: format!(
                        "the monitor stopped the run at step {} (see the summary)",
                        p.step
                    ),
                };
            }
            if p.flags & PROGRESS_FINISHED != 0 {
                break Ending {
                    reason: StopReason::Finished,
                    message: String::new(),
                };
            }
            let horizon = (p.next_round + window - 1).min(final_round);
            if horizon > d.clock.horizon {
                d.clock.horizon = horizon;
                d.publish_horizon(swarms)?;
            }
            if p.next_round != last_next {
                last_next = p.next_round;
                last_change = Instant::now();
            }
            // The bar is for eyes: redrawn a few times a second, not at every progress.
            if bar_drawn.elapsed() >= BAR_PERIOD {
                bar_drawn = Instant::now();
                bar.set_position((p.t / t_end * 1000.0) as u64);
                let rate = p.next_round as f64 / run_started.elapsed().as_secs_f64().max(1e-9);
                bar.set_message(format!(
                    "t {:.1}/{t_end}  {:.0} rounds/s  L {:.4e}",
                    p.t, rate, p.lyapunov
                ));
            }
        }
        // Children are reaped when one exits (SIGCHLD wakes the world) and at the idle
        // period's pace, not at every progress.
        let child_exited = crate::child_exits::drain(&exits);
        if (child_exited
            || children.has_unreported()
            || wake == Wake::Timeout
            || reaped.elapsed() >= IDLE_PERIOD)
            && let Some((role, label, pid, status)) = {
                reaped = Instant::now();
                children.poll()
            }
        {
            let expected = killed_by_world.contains(&pid);
            events.push(json!({
                "wall_ms": crate::run::wall_ms(), "kind": "process_lost", "process": label, "pid": pid, "step": step,
                "status": describe_status(status), "killed_by_world": expected,
            }));
            let done = restarts_of.get(&role).copied().unwrap_or(0);
            if let Some(refusal) = restart_refusal(sup, done) {
                let mut e = lost(role, &label, pid, status, &progress);
                e.message
                    .push_str(&format!("; {refusal}, so the run stops"));
                break e;
            }
            let detected = Instant::now();
            if let Role::Agent(k) = role {
                d.stash_recent(k);
            }
            // The dead process's ports block its successor (one publisher per service).
            d.node.domain().cleanup_dead_nodes();
            if let Role::Agent(k) = role {
                d.hand_over(k)?;
            }
            // Back off a little more with every restart of the same process.
            std::thread::sleep(Duration::from_millis(20 << done.min(6)));
            // A predecessor that published nothing leaves nothing to resume from.
            let resume = match role {
                Role::Agent(k) => !d.recent[k].is_empty(),
                Role::Monitor => true,
            };
            launcher.start(children, role, resume)?;
            restarts_of.insert(role, done + 1);
            if let (Role::Agent(k), true) = (role, spread && resume) {
                hand_overs.retain(|h| h.k != k);
                hand_overs.push(PendingHandOver::new(d, k, done + 1, None));
            }
            d.clock.restarts += 1;
            d.publish_clock()?;
            let new_pid = children.pid_of(role).unwrap_or(0);
            let resume_round = match role {
                Role::Agent(k) => d.recent[k].back().map(|(h, _)| h.round),
                Role::Monitor => None,
            };
            events.push(json!({
                "wall_ms": crate::run::wall_ms(), "kind": "restart", "process": label, "old_pid": pid, "pid": new_pid,
                "step": step, "restart": done + 1, "resume_round": resume_round,
                "restart_ms": detected.elapsed().as_secs_f64() * 1e3,
            }));
            tracing::warn!(
                "{label} (pid {pid}) {}; restarted as pid {new_pid}",
                describe_status(status)
            );
            last_change = Instant::now();
            continue;
        }
        // While a successor on another host is awaited, its deadline is the one that counts.
        if !awaiting_remote && last_change.elapsed() >= stall {
            let rounds = d.agent_rounds();
            let laggard = stalled_process(&rounds, d.clock.horizon);
            let describe: Vec<String> = rounds
                .iter()
                .enumerate()
                .map(|(k, rd)| {
                    format!(
                        "{} at {}",
                        r.scenario.swarm[k].name,
                        rd.map_or_else(
                            || "—".to_string(),
                            |x| format!("round {x} (step {})", x / per)
                        )
                    )
                })
                .collect();
            let message = format!(
                "the run stalled: the monitor logged nothing for stall_timeout_ms = {} (monitor at round {last_next}; {})",
                sup.stall_timeout_ms,
                describe.join(", ")
            );
            let pid = children.pid_of(laggard);
            if let Role::Agent(k) = laggard
                && opts.remote.contains(&k)
            {
                let last = d.recent[k].back().map(|(h, _)| h.pid);
                events.push(json!({
                    "wall_ms": crate::run::wall_ms(), "kind": "stall", "process": launcher.label(laggard),
                    "pid": last, "step": step, "message": message, "remote": true,
                }));
                let who = format!(
                    "{} (pid {} on another host)",
                    launcher.label(laggard),
                    last.map_or_else(|| "unknown".to_string(), |p| p.to_string())
                );
                let done = restarts_of.get(&laggard).copied().unwrap_or(0);
                let refusal = restart_refusal(sup, done);
                if refusal.is_none() {
                    // The world cannot start a process on another host: it hands the swarm
                    // over and waits for a successor started there.
                    restarts_of.insert(laggard, done + 1);
                    d.hand_over(k)?;
                    let deadline = Instant::now() + Duration::from_millis(sup.startup_timeout_ms);
                    hand_overs.retain(|h| h.k != k);
                    hand_overs.push(PendingHandOver::new(d, k, done + 1, Some(deadline)));
                    eprintln!(
                        "{message}\n  {who} holds the run up; waiting up to startup_timeout_ms = {} for its successor. On that host stop it if it still runs, then start:\n  {}",
                        sup.startup_timeout_ms,
                        launcher.remote_command_line(k)
                    );
                    continue;
                }
                break Ending {
                    reason: StopReason::Faulted,
                    message: format!(
                        "error: {message}\n  {who} holds the run up; {}, so the run stops",
                        refusal.unwrap_or_default()
                    ),
                };
            }
            if sup.restart == RestartPolicy::OnFailure
                && let Some(pid) = pid
            {
                // Kill the process that holds everyone up; its loss restarts it above.
                events.push(json!({
                    "wall_ms": crate::run::wall_ms(), "kind": "stall", "process": launcher.label(laggard), "pid": pid,
                    "step": step, "message": message,
                }));
                tracing::warn!("{message}: killing {} (pid {pid})", launcher.label(laggard));
                killed_by_world.push(pid);
                // SAFETY: kill has no memory-safety preconditions.
                unsafe {
                    libc::kill(pid as i32, libc::SIGKILL);
                }
                last_change = Instant::now();
                continue;
            }
            break Ending {
                reason: StopReason::Faulted,
                message: format!("error: {message}"),
            };
        }
    };
    bar.finish_and_clear();
    tracing::debug!(
        "run ended after {:.3} s: {:?}",
        started.elapsed().as_secs_f64(),
        ending
    );
    Ok(ending)
}

/// Why the restart policy allows no further restart of a process restarted `done` times
/// already; None if it allows one.
fn restart_refusal(sup: &lbcs::scenario::SupervisionSpec, done: u32) -> Option<String> {
    match sup.restart {
        RestartPolicy::Never => Some("restart = \"never\"".to_string()),
        RestartPolicy::OnFailure if done >= sup.max_restarts => Some(format!(
            "it was restarted max_restarts = {} times already",
            sup.max_restarts
        )),
        RestartPolicy::OnFailure => None,
    }
}

/// A lost agent's hand-over that no successor has taken yet, in a run spread over hosts. No
/// history crosses a link, so the world sends the hand-over again, at a falling rate, until a
/// state from another process than the predecessor shows that the successor took over.
struct PendingHandOver {
    k: usize,
    /// The predecessor's pid, from its latest state (None if it published none).
    predecessor: Option<u32>,
    /// The latest round the predecessor had published.
    round: u64,
    /// Set when the agent runs on another host: the world cannot start its successor and
    /// waits for one until this deadline.
    remote_deadline: Option<Instant>,
    restart: u32,
    since: Instant,
    next_send: Instant,
    period: Duration,
}

enum HandOverState {
    Pending,
    /// The successor published its first state of its own.
    Taken(StateHeader),
    /// The predecessor on another host was only slow: it published again.
    CameBack(StateHeader),
    /// No successor on another host by the deadline (only a remote agent's hand-over has one).
    GaveUp,
}

/// Longest pause between two sends of a pending hand-over.
const HAND_OVER_PERIOD_MAX: Duration = Duration::from_secs(1);

impl PendingHandOver {
    fn new(d: &Domain, k: usize, restart: u32, remote_deadline: Option<Instant>) -> Self {
        let now = Instant::now();
        PendingHandOver {
            k,
            predecessor: d.recent[k].back().map(|(h, _)| h.pid),
            round: d.recent[k].back().map_or(0, |(h, _)| h.round),
            remote_deadline,
            restart,
            since: now,
            next_send: now + lbcs::join::ANNOUNCE_PERIOD,
            period: lbcs::join::ANNOUNCE_PERIOD,
        }
    }

    /// Where the hand-over stands, from the latest state of the swarm.
    fn follow(&self, d: &mut Domain) -> HandOverState {
        d.stash_recent(self.k);
        let latest = d.recent[self.k].back().map(|(h, _)| *h);
        match latest {
            Some(h) if Some(h.pid) != self.predecessor => HandOverState::Taken(h),
            Some(h) if self.remote_deadline.is_some() && h.round > self.round => {
                HandOverState::CameBack(h)
            }
            _ if self.remote_deadline.is_some_and(|t| Instant::now() >= t) => HandOverState::GaveUp,
            _ => HandOverState::Pending,
        }
    }

    /// Sends the hand-over again when it is due.
    fn resend_when_due(&mut self, d: &mut Domain) -> Result<(), Failure> {
        let now = Instant::now();
        if now >= self.next_send {
            if self.remote_deadline.is_some() {
                // A successor on another host joins like any process: it needs the scenario.
                d.publish_scenario()?;
            }
            d.hand_over(self.k)?;
            self.period = (self.period * 2).min(HAND_OVER_PERIOD_MAX);
            self.next_send = now + self.period;
        }
        Ok(())
    }
}

/// Who holds a stalled run up: the agent furthest behind, or the monitor when every agent
/// waits at the horizon.
fn stalled_process(rounds: &[Option<u64>], horizon: u64) -> Role {
    let slowest = rounds
        .iter()
        .enumerate()
        .min_by_key(|(_, r)| r.unwrap_or(0))
        .map(|(k, r)| (k, r.unwrap_or(0)));
    match slowest {
        Some((_, r)) if r >= horizon => Role::Monitor,
        Some((k, _)) => Role::Agent(k),
        None => Role::Monitor,
    }
}
