//! The world's children: spawning (one helper for every child process the world starts,
//! the bench's peers included), the process group, the stop ladder and reaping, and the
//! [`Launcher`] that knows how to start (and restart) each of the run's processes.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use lbcs::doorbell;
use lbcs::error::{Failure, exit};
use lbcs::scenario::Resolved;

use crate::placement::{AgentProcesses, Placement};

/// Time the children get to exit by themselves after the stop command.
pub const STOP_GRACE: Duration = Duration::from_secs(2);
/// Time between SIGTERM and SIGKILL on the stop ladder.
const TERM_GRACE: Duration = Duration::from_secs(1);

/// What a child is told when this process dies, and whether it may start without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrphanGuard {
    /// A process of the run: SIGTERM, which it takes for an orderly stop — at its next wait it
    /// sees that the world is gone, drops its ports and its node, and iceoryx2 removes them
    /// (with the world's dead node) — instead of leaving them in the run's domain as SIGKILL
    /// would. One that is stopped (SIGSTOP) when the world dies is ended by the SIGHUP the
    /// kernel sends to the stopped members of a process group that lost its parent. It exits
    /// at once if this process died before the guard was in place.
    StopInOrder,
    /// A bench peer: SIGKILL, since it may be spinning, where it looks at no termination
    /// request; it has stall timeouts of its own, so it need not check for an early orphaning.
    Kill,
}

/// Prepares `cmd` to start a child that ends with this process, however this process dies, as
/// `guard` says, and inherits each `(fd, target)` of `fds` at `target`. A descriptor placed at
/// [`doorbell::INHERITED_FD`] is the run's doorbell page, and the child is told so.
pub fn guard_child(cmd: &mut Command, fds: &[(i32, i32)], guard: OrphanGuard) {
    match fds.iter().any(|&(_, at)| at == doorbell::INHERITED_FD) {
        true => cmd.env(doorbell::ENV, doorbell::INHERITED_FD.to_string()),
        false => cmd.env_remove(doorbell::ENV),
    };
    let parent = std::process::id() as i32;
    let fds = fds.to_vec();
    let (signal, exit_if_orphaned) = match guard {
        OrphanGuard::StopInOrder => (libc::SIGTERM, true),
        OrphanGuard::Kill => (libc::SIGKILL, false),
    };
    // SAFETY: only async-signal-safe calls (prctl, getppid, _exit, dup2) run between fork
    // and exec.
    unsafe {
        cmd.pre_exec(move || {
            // Orphan guard: the kernel signals the child when its parent dies, however it dies.
            libc::prctl(libc::PR_SET_PDEATHSIG, signal);
            if exit_if_orphaned && libc::getppid() != parent {
                libc::_exit(exit::RUNTIME_FAULT);
            }
            for &(fd, target) in &fds {
                // dup2 clears close-on-exec on the copy: the child inherits it.
                if libc::dup2(fd, target) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
}

/// A process of the run. An agent process is named by the first swarm it serves (see
/// [`Launcher::role_of`]); where it serves several, `Agent(k)` of any of them finds it in
/// [`Children::pid_of`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Monitor,
    Agent(usize),
}

#[derive(Debug)]
struct ChildProc {
    role: Role,
    label: String,
    /// The swarms it serves (none for the monitor).
    swarms: Vec<usize>,
    child: Child,
    status: Option<ExitStatus>,
}

pub fn describe_status(s: ExitStatus) -> String {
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

/// A child that exited.
#[derive(Debug)]
pub struct Exit {
    pub role: Role,
    pub label: String,
    /// The swarms it served (none for the monitor).
    pub swarms: Vec<usize>,
    pub pid: u32,
    pub status: ExitStatus,
}

impl Children {
    /// No children yet; each one spawned gets the doorbell page `doorbells_fd` if there is one.
    pub fn new(doorbells_fd: Option<i32>) -> Self {
        Children {
            doorbells_fd,
            ..Children::default()
        }
    }

    fn spawn(
        &mut self,
        (role, label, swarms): (Role, String, Vec<usize>),
        program: &Path,
        args: &[String],
    ) -> Result<(), Failure> {
        let mut cmd = Command::new(program);
        cmd.args(args);
        cmd.process_group(self.pgid.unwrap_or(0));
        let bells: Vec<(i32, i32)> = self
            .doorbells_fd
            .map(|fd| (fd, doorbell::INHERITED_FD))
            .into_iter()
            .collect();
        guard_child(&mut cmd, &bells, OrphanGuard::StopInOrder);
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
            swarms,
            child,
            status: None,
        });
        Ok(())
    }

    /// Reaps children that exited; returns the earliest one reaped and not returned before.
    /// Two children can exit between two calls (both agents killed in one step): the others
    /// wait their turn in `unreported` (see [`Children::has_unreported`]).
    pub fn poll(&mut self) -> Option<Exit> {
        for p in &mut self.procs {
            if p.status.is_none()
                && let Ok(Some(s)) = p.child.try_wait()
            {
                p.status = Some(s);
                self.unreported.push_back(Exit {
                    role: p.role,
                    label: p.label.clone(),
                    swarms: p.swarms.clone(),
                    pid: p.child.id(),
                    status: s,
                });
            }
        }
        self.unreported.pop_front()
    }

    /// Whether a reaped child waits to be returned by [`Children::poll`]: its SIGCHLD has
    /// been drained already, so nothing else would wake the caller for it.
    pub fn has_unreported(&self) -> bool {
        !self.unreported.is_empty()
    }

    /// Pid of the running incarnation of `role`: for an agent, the process that serves its
    /// swarm.
    pub fn pid_of(&self, role: Role) -> Option<u32> {
        let plays = |p: &ChildProc| match role {
            Role::Monitor => p.role == role,
            Role::Agent(k) => p.swarms.contains(&k),
        };
        self.procs
            .iter()
            .rev()
            .find(|p| plays(p) && p.status.is_none())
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
    pub fn stop_ladder(&mut self) {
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

/// How to start (and restart) each of the run's processes.
pub struct Launcher {
    monitor_bin: PathBuf,
    agent_bin: PathBuf,
    monitor_args: Vec<String>,
    /// Each agent process's arguments.
    agent_args: Vec<Vec<String>>,
    processes: AgentProcesses,
    names: Vec<String>,
    run_id: String,
    /// Faults an agent carries out itself (`--fault` of lbcs-agent), by swarm. Only the first
    /// incarnation gets them: a restarted agent must redo its predecessor's work unharmed.
    agent_faults: Vec<Vec<String>>,
}

/// What the command lines of a run's processes carry besides the run id.
pub struct LaunchArgs<'a> {
    /// This world's iceoryx2 domain in a run spread over hosts (`--domain`).
    pub domain: Option<&'a str>,
    /// Appended to every agent's command line (the bench's hidden agent flags).
    pub extra_agent_args: &'a [String],
    /// Which swarms each agent process serves, and where each runs.
    pub processes: AgentProcesses,
    pub placement: Placement,
    /// Appended to the monitor's command line (the bench's hidden monitor flags).
    pub extra_monitor_args: &'a [String],
    /// The `--fault` values of each swarm's first agent.
    pub agent_faults: Vec<Vec<String>>,
    /// `--trace`: the directory every process writes its track of the timeline into.
    pub trace: Option<&'a Path>,
}

impl Launcher {
    pub fn new(r: &Resolved, run_id: &str, out: &Path, args: LaunchArgs) -> Self {
        let mut domain_args: Vec<String> = match args.domain {
            Some(d) => vec!["--domain".into(), d.to_string()],
            None => Vec::new(),
        };
        if let Some(dir) = args.trace {
            domain_args.extend(["--trace".into(), dir.display().to_string()]);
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
            .chain(args.extra_monitor_args.iter().cloned())
            .collect(),
            agent_args: (0..args.processes.count())
                .map(|p| {
                    let mut agent = vec!["--run".to_string(), run_id.to_string()];
                    for &k in args.processes.swarms(p) {
                        agent.extend(["--swarm".into(), r.scenario.swarm[k].name.clone()]);
                    }
                    agent.extend(domain_args.iter().cloned());
                    agent.extend(args.placement.agent_args(p));
                    agent.extend(args.extra_agent_args.iter().cloned());
                    agent
                })
                .collect(),
            processes: args.processes,
            names: r.scenario.swarm.iter().map(|s| s.name.clone()).collect(),
            run_id: run_id.to_string(),
            agent_faults: args.agent_faults,
        }
    }

    /// What to start on another host for swarm k's agent (it joins or takes over alike).
    pub fn remote_command_line(&self, k: usize) -> String {
        format!(
            "lbcs-agent --run {} --swarm {} --domain <that host's domain>",
            self.run_id, self.names[k]
        )
    }

    /// The role of the agent process that serves swarm k: `Agent` of its first swarm.
    pub fn role_of(&self, k: usize) -> Role {
        Role::Agent(self.swarms_of(k)[0])
    }

    /// The agent processes that serve the swarms of `local`, each once, in order.
    pub fn agent_roles(&self, local: &[usize]) -> Vec<Role> {
        let mut roles: Vec<Role> = local.iter().map(|&k| self.role_of(k)).collect();
        roles.dedup();
        roles
    }

    /// How `role` is named in messages: `agent `red``, or for a process that serves several
    /// swarms `agent `s0` … `s7` (8 swarms)`.
    pub fn label(&self, role: Role) -> String {
        let k = match role {
            Role::Monitor => return "the monitor".into(),
            Role::Agent(k) => k,
        };
        let served = self.swarms_of(k);
        match served {
            [one] => format!("agent `{}`", self.names[*one]),
            [first, .., last] if served.len() > 3 => format!(
                "agent `{}` … `{}` ({} swarms)",
                self.names[*first],
                self.names[*last],
                served.len()
            ),
            several => {
                let names: Vec<String> = several
                    .iter()
                    .map(|&s| format!("`{}`", self.names[s]))
                    .collect();
                format!("agent {}", names.join(", "))
            }
        }
    }

    /// The swarms served by the process that serves swarm k.
    pub fn swarms_of(&self, k: usize) -> &[usize] {
        self.processes.swarms(self.processes.process_of(k))
    }

    fn program_and_args(&self, role: Role) -> (&Path, &[String]) {
        match role {
            Role::Monitor => (&self.monitor_bin, &self.monitor_args),
            Role::Agent(k) => (
                &self.agent_bin,
                &self.agent_args[self.processes.process_of(k)],
            ),
        }
    }

    /// What a user types to start `role` by hand (`--no-spawn`).
    pub fn command_line(&self, role: Role) -> String {
        let (program, args) = self.program_and_args(role);
        format!("{} {}", program.display(), args.join(" "))
    }

    /// Starts `role`; `resume` makes it rejoin a run in progress from shared memory.
    pub fn start(&self, children: &mut Children, role: Role, resume: bool) -> Result<(), Failure> {
        let (program, args) = self.program_and_args(role);
        let mut args = args.to_vec();
        // Spawned children report only warnings and errors: the world speaks for the run.
        args.push("-q".into());
        let (role, swarms) = match role {
            Role::Monitor => (role, Vec::new()),
            Role::Agent(k) => (self.role_of(k), self.swarms_of(k).to_vec()),
        };
        if resume {
            args.push("--resume".into());
        } else {
            for f in swarms.iter().flat_map(|&k| &self.agent_faults[k]) {
                args.extend(["--fault".to_string(), f.clone()]);
            }
        }
        children.spawn((role, self.label(role), swarms), program, &args)
    }
}

pub fn sibling_binary(name: &str) -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join(name)))
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from(name))
}
