//! The world's supervision of a run: joining (everyone connects, then the go), then a tick of
//! named handlers until the run ends: connections, the fault plan, hand-overs across hosts,
//! the monitor's progress (the horizon), a lost child (recovery: restart and hand-over) and a
//! stall.
//!
//! The world is not on the critical path of a round: agents wake each other directly; the
//! world only moves the horizon when the monitor reports progress.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use iceoryx2::prelude::WaitSetGuard;
use indicatif::{ProgressBar, ProgressStyle};
use lbcs::error::Failure;
use lbcs::integrate;
use lbcs::protocol::{
    PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Phase, Progress, StateHeader, StopReason,
};
use lbcs::scenario::{Resolved, RestartPolicy, SupervisionSpec};
use lbcs::transport::{self, Svc, Wake, WatchedFd};

use crate::child_exits;
use crate::children::{Children, Exit, Launcher, Role, describe_status};
use crate::events::{EventLog, WorldEvent};
use crate::faults;
use crate::handover::{HandOverState, PendingHandOver};
use crate::ports::WorldPorts;
use crate::timeline::Timeline;

/// A run spread over hosts starts this long after the last process announced itself: the
/// links then have had time to bridge every service (they discover new ones every 100 ms),
/// so that no start sample is sent before the other hosts subscribe to it.
const SPREAD_SETTLE: Duration = Duration::from_millis(300);
/// The world's own wake-up period when nothing happens: child reaping and the progress bar.
const IDLE_PERIOD: Duration = Duration::from_millis(100);
const BAR_PERIOD: Duration = Duration::from_millis(100);

/// How the world decided to end the run.
#[derive(Debug, Clone)]
pub struct Ending {
    pub reason: StopReason,
    pub message: String,
}

impl Ending {
    fn interrupted() -> Self {
        Ending {
            reason: StopReason::Interrupted,
            message: "interrupted: stopping the run".into(),
        }
    }

    pub fn faulted(message: String) -> Self {
        Ending {
            reason: StopReason::Faulted,
            message,
        }
    }

    /// A child lost, to stay lost.
    fn lost(exit: &Exit, progress: &Option<Progress>) -> Self {
        let step = progress.map_or(0, |p| p.step);
        let which = match exit.role {
            Role::Monitor => "the monitor",
            Role::Agent(_) => &exit.label,
        };
        Ending::faulted(format!(
            "error: {which} (pid {}) {} near step {step}",
            exit.pid,
            describe_status(exit.status)
        ))
    }
}

/// The processes this world does not start itself.
pub struct ByHand<'a> {
    /// `--no-spawn`: every process is started by hand.
    pub no_spawn: bool,
    /// The swarms whose agents run on other hosts (`--remote`): never spawned, never restarted.
    pub remote: &'a [usize],
}

/// What the world waits on: its inbox (and the guard that attaches it), and the descriptor a
/// lost child makes readable.
struct Waits<'w, 'i> {
    inbox: &'i transport::Inbox,
    guard: &'w WaitSetGuard<'i, 'i, Svc>,
    exits: &'w WatchedFd,
}

/// A run spread over hosts while it joins: who announced itself, and since when everyone has.
struct Announcements {
    announced: Vec<bool>,
    ready_since: Option<Instant>,
    resent: Instant,
}

pub struct Supervisor<'a> {
    r: &'a Resolved,
    sup: &'a SupervisionSpec,
    ports: &'a mut WorldPorts,
    children: &'a mut Children,
    launcher: &'a Launcher,
    log: &'a mut EventLog,
    by_hand: ByHand<'a>,
    swarms: usize,
    spread: bool,
    progress: Option<Progress>,
    /// The monitor's next round when it last moved, and when something last moved.
    last_next: u64,
    last_change: Instant,
    run_started: Instant,
    plan: faults::Plan,
    restarts_of: HashMap<Role, u32>,
    /// Processes the world killed itself (stalled ones): their loss is expected.
    killed_by_world: Vec<u32>,
    /// Hidden until the go.
    bar: ProgressBar,
    bar_drawn: Instant,
    reaped: Instant,
    /// Across hosts: hand-overs that a successor has not taken yet.
    hand_overs: Vec<PendingHandOver>,
    /// `--trace`: the go and every move of the horizon go on the world's track.
    timeline: Option<&'a mut Timeline>,
}

impl<'a> Supervisor<'a> {
    pub fn new(
        r: &'a Resolved,
        ports: &'a mut WorldPorts,
        children: &'a mut Children,
        launcher: &'a Launcher,
        log: &'a mut EventLog,
        by_hand: ByHand<'a>,
    ) -> Self {
        let spread = ports.node.is_spread_over_hosts();
        let now = Instant::now();
        Supervisor {
            r,
            sup: &r.scenario.supervision,
            ports,
            children,
            launcher,
            log,
            by_hand,
            swarms: r.model.swarm_count(),
            spread,
            progress: None,
            last_next: 0,
            last_change: now,
            run_started: now,
            plan: faults::Plan::new(r),
            restarts_of: HashMap::new(),
            killed_by_world: Vec::new(),
            bar: ProgressBar::hidden(),
            bar_drawn: now,
            reaped: now,
            hand_overs: Vec::new(),
            timeline: None,
        }
    }

    /// A supervisor that puts the go and the horizon on `timeline` (a traced run).
    pub fn traced(mut self, timeline: Option<&'a mut Timeline>) -> Self {
        self.timeline = timeline;
        self
    }

    /// Supervises the run until it ends; `started` is when the world created its ports.
    pub fn supervise(
        &mut self,
        inbox: &transport::Inbox,
        started: Instant,
    ) -> Result<Ending, Failure> {
        let guard = inbox.attach()?;
        let exits = child_exits::watch()?;
        let _exits_guard = inbox.attach_fd(&exits)?;
        let waits = Waits {
            inbox,
            guard: &guard,
            exits: &exits,
        };
        if let Some(ending) = self.await_everyone(&waits)? {
            return Ok(ending);
        }
        self.go()?;
        let ending = loop {
            if let Some(ending) = self.tick(&waits)? {
                break ending;
            }
        };
        self.bar.finish_and_clear();
        tracing::debug!(
            "run ended after {:.3} s: {:?}",
            started.elapsed().as_secs_f64(),
            ending
        );
        Ok(ending)
    }

    /// Joining: everyone connects; None when they have, or how the run ends before the go.
    /// The start-up deadline is `startup_timeout_ms` after the last process that connected:
    /// a run of many swarms on few CPUs may take longer than that in all, but never stalls
    /// that long while it makes progress.
    fn await_everyone(&mut self, w: &Waits<'_, '_>) -> Result<Option<Ending>, Failure> {
        let startup = Duration::from_millis(self.sup.startup_timeout_ms);
        let mut join_deadline = Instant::now() + startup;
        let mut missing = self.swarms + 1;
        let mut announcements = Announcements {
            announced: vec![false; self.swarms],
            ready_since: None,
            resent: Instant::now(),
        };
        loop {
            self.ports.update_joining_connections();
            self.ports.latest_progress(&mut self.progress)?;
            let monitor_ready = self.progress.is_some_and(|p| p.flags & PROGRESS_READY != 0);
            if self.spread {
                if self.everyone_announced(&mut announcements, w.inbox, monitor_ready)? {
                    return Ok(None);
                }
            } else {
                let not_connected = self.ports.not_connected();
                if monitor_ready && not_connected.is_empty() {
                    return Ok(None);
                }
                if not_connected.len() < missing {
                    missing = not_connected.len();
                    join_deadline = Instant::now() + startup;
                }
            }
            if let Some(exit) = self.children.poll() {
                return Ok(Some(Ending::faulted(format!(
                    "error: {} (pid {}) {} while joining the run",
                    exit.label,
                    exit.pid,
                    describe_status(exit.status)
                ))));
            }
            // Processes started by hand (here or on other hosts) take as long as they take.
            if !self.by_hand.no_spawn
                && self.by_hand.remote.is_empty()
                && Instant::now() >= join_deadline
            {
                return Ok(Some(Ending::faulted(
                    self.not_connected_message(monitor_ready),
                )));
            }
            // Joiners notify the world; the re-notify below delivers the clock history to them.
            if w.inbox.wait(w.guard, Duration::from_millis(20))? == Wake::Terminate {
                return Ok(Some(Ending::interrupted()));
            }
            self.ports.notify_everyone();
        }
    }

    /// Why the start-up deadline passed: which processes did not connect, and what to do.
    fn not_connected_message(&self, monitor_ready: bool) -> String {
        let mut names: Vec<String> = Vec::new();
        for p in self.ports.not_connected() {
            names.push(match p {
                Some(k) => format!("agent `{}`", self.r.scenario.swarm[k].name),
                None => "the monitor".to_string(),
            });
        }
        if names.is_empty() && !monitor_ready {
            names.push("the monitor (connected, not ready)".to_string());
        }
        let total = self.swarms + 1;
        let shown = names.len().min(8);
        let more = match names.len() - shown {
            0 => String::new(),
            n => format!(" and {n} more"),
        };
        format!(
            "error: the run's processes did not all connect within startup_timeout_ms = {} of the last one that did: {}{more} did not ({} of {total} connected)\n  fix: look for their messages above; a run of many swarms on a loaded machine may need a larger [supervision] startup_timeout_ms",
            self.sup.startup_timeout_ms,
            names[..shown].join(", "),
            total.saturating_sub(names.len()),
        )
    }

    /// A run spread over hosts: whether everyone announced itself long enough ago.
    fn everyone_announced(
        &mut self,
        a: &mut Announcements,
        inbox: &transport::Inbox,
        monitor_ready: bool,
    ) -> Result<bool, Failure> {
        for k in inbox.take_announced() {
            if let Some(announced) = a.announced.get_mut(k) {
                *announced = true;
            }
        }
        // The ports of processes in other domains cannot be counted from here; their
        // announcements stand in, and no history crosses a link: repeat the scenario
        // and the clock for those still joining.
        if monitor_ready && a.announced.iter().all(|&x| x) {
            let since = *a.ready_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= SPREAD_SETTLE {
                return Ok(true);
            }
        }
        if a.resent.elapsed() >= lbcs::join::ANNOUNCE_PERIOD * 2 {
            a.resent = Instant::now();
            self.ports.publish_scenario()?;
            self.ports.send_clock()?;
        }
        Ok(false)
    }

    /// The go: the run's phase and first horizon.
    fn go(&mut self) -> Result<(), Failure> {
        let window = self.r.scenario.lockstep.window;
        let clock = &mut self.ports.clock;
        clock.phase = Phase::Running as u32;
        clock.go_unix_ns = lbcs::impairment::unix_now_ns();
        clock.horizon = (window - 1).min(clock.final_round);
        let horizon = clock.horizon;
        self.ports.publish_clock()?;
        if let Some(timeline) = self.timeline.as_deref_mut() {
            timeline.go(horizon);
        }
        self.bar = progress_bar();
        let now = Instant::now();
        self.last_change = now;
        self.run_started = now;
        self.bar_drawn = now;
        self.reaped = now;
        Ok(())
    }

    /// One wake-up of the running world; Some when the run ends.
    fn tick(&mut self, w: &Waits<'_, '_>) -> Result<Option<Ending>, Failure> {
        let timeout = match self.children.has_unreported() {
            true => Duration::ZERO,
            false => self.plan.next_wait(IDLE_PERIOD),
        };
        let wake = w.inbox.wait(w.guard, timeout)?;
        if wake == Wake::Terminate {
            return Ok(Some(Ending::interrupted()));
        }
        self.connections()?;
        let step = self.progress.map_or(0, |p| p.step);
        self.fault_plan(step)?;
        if let Some(ending) = self.follow_hand_overs(step)? {
            return Ok(Some(ending));
        }
        let awaiting_remote = self.hand_overs.iter().any(|h| h.remote_deadline.is_some());
        if let Some(ending) = self.follow_progress()? {
            return Ok(Some(ending));
        }
        if let Some(exit) = self.reap(wake, w.exits) {
            return self.recover(exit, step);
        }
        // While a successor on another host is awaited, its deadline is the one that counts.
        let stall = Duration::from_millis(self.sup.stall_timeout_ms);
        if !awaiting_remote && self.last_change.elapsed() >= stall {
            return self.stall(step);
        }
        Ok(None)
    }

    /// Serves who connected, takes the monitor's latest progress, and keeps the heartbeat of
    /// a run spread over hosts.
    fn connections(&mut self) -> Result<(), Failure> {
        self.ports.update_connections();
        self.ports.latest_progress(&mut self.progress)?;
        if self.spread && self.ports.clock_sent.elapsed() >= lbcs::join::HEARTBEAT_PERIOD {
            self.ports.send_clock()?;
        }
        Ok(())
    }

    /// Carries out the faults due at the monitor's progress, and continues stopped processes.
    fn fault_plan(&mut self, step: u64) -> Result<(), Failure> {
        let next_round = self.progress.map_or(0, |p| p.next_round);
        if self.plan.due(
            step,
            next_round,
            self.children,
            self.log,
            &mut self.ports.clock.faults,
        ) {
            self.ports.publish_clock()?;
        }
        self.plan.resume_stopped(self.log);
        Ok(())
    }

    /// Follows the hand-overs no successor has taken yet; Some when the run must stop.
    fn follow_hand_overs(&mut self, step: u64) -> Result<Option<Ending>, Failure> {
        let mut i = 0;
        while i < self.hand_overs.len() {
            match self.hand_overs[i].follow(self.ports) {
                HandOverState::Pending => {
                    self.hand_overs[i].resend_when_due(self.ports)?;
                    i += 1;
                    continue;
                }
                HandOverState::Taken(first) if self.hand_overs[i].remote_deadline.is_some() => {
                    self.remote_successor_took_over(i, first, step)?;
                }
                HandOverState::Taken(_) => {}
                HandOverState::CameBack(state) => {
                    let label = self.launcher.label(Role::Agent(self.hand_overs[i].k));
                    self.log.push(WorldEvent::StallEnded {
                        process: label.clone(),
                        pid: state.pid,
                        step,
                        round: state.round,
                        remote: true,
                    });
                    tracing::warn!("{label} (pid {}) goes on by itself", state.pid);
                }
                HandOverState::GaveUp => return Ok(Some(self.no_successor(i))),
            }
            self.last_change = Instant::now();
            self.hand_overs.swap_remove(i);
        }
        Ok(None)
    }

    fn remote_successor_took_over(
        &mut self,
        i: usize,
        first: StateHeader,
        step: u64,
    ) -> Result<(), Failure> {
        // The world restarted nothing itself: the successor's arrival is the restart.
        self.ports.clock.restarts += 1;
        self.ports.publish_clock()?;
        let h = &self.hand_overs[i];
        let label = self.launcher.label(Role::Agent(h.k));
        self.log.push(WorldEvent::Restart {
            process: label.clone(),
            old_pid: h.predecessor,
            pid: first.pid,
            step,
            restart: h.restart,
            resume_round: Some(first.round.saturating_sub(1)),
            restart_ms: h.since.elapsed().as_secs_f64() * 1e3,
            remote: true,
        });
        tracing::warn!("{label} took over on another host as pid {}", first.pid);
        Ok(())
    }

    fn no_successor(&self, i: usize) -> Ending {
        let h = &self.hand_overs[i];
        Ending::faulted(format!(
            "error: no successor of {} (pid {} on another host) took over within startup_timeout_ms = {}, so the run stops\n  fix: start `{}` on that host in time (a supervisor there can), or raise startup_timeout_ms",
            self.launcher.label(Role::Agent(h.k)),
            h.predecessor
                .map_or_else(|| "unknown".to_string(), |p| p.to_string()),
            self.sup.startup_timeout_ms,
            self.launcher.remote_command_line(h.k)
        ))
    }

    /// The monitor's progress: the end of the run, the horizon, the bar.
    fn follow_progress(&mut self) -> Result<Option<Ending>, Failure> {
        let Some(p) = self.progress else {
            return Ok(None);
        };
        if p.flags & PROGRESS_ABORT != 0 {
            return Ok(Some(Ending {
                reason: StopReason::Aborted,
                message: format!(
                    "the monitor stopped the run at step {} (see the summary)",
                    p.step
                ),
            }));
        }
        if p.flags & PROGRESS_FINISHED != 0 {
            return Ok(Some(Ending {
                reason: StopReason::Finished,
                message: String::new(),
            }));
        }
        let window = self.r.scenario.lockstep.window;
        let horizon = (p.next_round + window - 1).min(self.ports.clock.final_round);
        if horizon > self.ports.clock.horizon {
            self.ports.clock.horizon = horizon;
            self.ports.publish_horizon(self.swarms)?;
            if let Some(timeline) = self.timeline.as_deref_mut() {
                timeline.horizon(horizon);
            }
        }
        if p.next_round != self.last_next {
            self.last_next = p.next_round;
            self.last_change = Instant::now();
        }
        // The bar is for eyes: redrawn a few times a second, not at every progress.
        if self.bar_drawn.elapsed() >= BAR_PERIOD {
            self.bar_drawn = Instant::now();
            let t_end = self.r.scenario.time.t_end;
            self.bar.set_position((p.t / t_end * 1000.0) as u64);
            let rate = p.next_round as f64 / self.run_started.elapsed().as_secs_f64().max(1e-9);
            self.bar.set_message(format!(
                "t {:.1}/{t_end}  {:.0} rounds/s  L {:.4e}",
                p.t, rate, p.lyapunov
            ));
        }
        Ok(None)
    }

    /// Children are reaped when one exits (SIGCHLD wakes the world) and at the idle
    /// period's pace, not at every progress.
    fn reap(&mut self, wake: Wake, exits: &WatchedFd) -> Option<Exit> {
        let child_exited = child_exits::drain(exits);
        if child_exited
            || self.children.has_unreported()
            || wake == Wake::Timeout
            || self.reaped.elapsed() >= IDLE_PERIOD
        {
            self.reaped = Instant::now();
            return self.children.poll();
        }
        None
    }

    /// Recovery from a lost child: restarted (and its swarm handed over) if the restart
    /// policy allows it; Some when the run must stop.
    fn recover(&mut self, exit: Exit, step: u64) -> Result<Option<Ending>, Failure> {
        let expected = self.killed_by_world.contains(&exit.pid);
        self.log.push(WorldEvent::ProcessLost {
            process: exit.label.clone(),
            pid: exit.pid,
            step,
            status: describe_status(exit.status),
            killed_by_world: expected,
        });
        let done = self.restarts_of.get(&exit.role).copied().unwrap_or(0);
        if let Some(refusal) = restart_refusal(self.sup, done) {
            let mut ending = Ending::lost(&exit, &self.progress);
            ending
                .message
                .push_str(&format!("; {refusal}, so the run stops"));
            return Ok(Some(ending));
        }
        self.restart(&exit, done, step)?;
        Ok(None)
    }

    /// Restarts a lost child that was restarted `done` times before; a lost agent's swarms
    /// are handed over to its successor first.
    fn restart(&mut self, exit: &Exit, done: u32, step: u64) -> Result<(), Failure> {
        let detected = Instant::now();
        let role = exit.role;
        for &k in &exit.swarms {
            self.ports.stash_recent(k);
        }
        // The dead process's ports block its successor (one publisher per service).
        self.ports.node.domain().cleanup_dead_nodes();
        for &k in &exit.swarms {
            self.ports.hand_over(k)?;
        }
        // Back off a little more with every restart of the same process.
        std::thread::sleep(Duration::from_millis(20 << done.min(6)));
        // A predecessor that published nothing leaves nothing to resume from.
        let resume = match role {
            Role::Agent(_) => exit
                .swarms
                .iter()
                .any(|&k| !self.ports.recent[k].is_empty()),
            Role::Monitor => true,
        };
        self.launcher.start(self.children, role, resume)?;
        self.restarts_of.insert(role, done + 1);
        if self.spread && resume {
            for &k in &exit.swarms {
                self.await_hand_over(k, done + 1, None);
            }
        }
        self.ports.clock.restarts += 1;
        self.ports.publish_clock()?;
        let new_pid = self.children.pid_of(role).unwrap_or(0);
        let resume_round = match role {
            Role::Agent(k) => self.ports.recent[k].back().map(|(h, _)| h.round),
            Role::Monitor => None,
        };
        self.log.push(WorldEvent::Restart {
            process: exit.label.clone(),
            old_pid: Some(exit.pid),
            pid: new_pid,
            step,
            restart: done + 1,
            resume_round,
            restart_ms: detected.elapsed().as_secs_f64() * 1e3,
            remote: false,
        });
        tracing::warn!(
            "{} (pid {}) {}; restarted as pid {new_pid}",
            exit.label,
            exit.pid,
            describe_status(exit.status)
        );
        self.last_change = Instant::now();
        Ok(())
    }

    /// Follows swarm k's hand-over until a successor takes it (or, with a `remote_deadline`,
    /// until that deadline).
    fn await_hand_over(&mut self, k: usize, restart: u32, remote_deadline: Option<Instant>) {
        self.hand_overs.retain(|h| h.k != k);
        self.hand_overs.push(PendingHandOver::new(
            self.ports,
            k,
            restart,
            remote_deadline,
        ));
    }

    /// Nothing moved for stall_timeout_ms: the process that holds the run up is killed (and
    /// so restarted) or awaited on another host; Some when the run must stop.
    fn stall(&mut self, step: u64) -> Result<Option<Ending>, Failure> {
        let rounds = self.ports.agent_rounds();
        let laggard = match stalled_process(&rounds, self.ports.clock.horizon) {
            Role::Agent(k) if !self.by_hand.remote.contains(&k) => self.launcher.role_of(k),
            other => other,
        };
        let message = self.stall_message(&rounds);
        let pid = self.children.pid_of(laggard);
        if let Role::Agent(k) = laggard
            && self.by_hand.remote.contains(&k)
        {
            return self.remote_stall(k, step, message);
        }
        if self.sup.restart == RestartPolicy::OnFailure
            && let Some(pid) = pid
        {
            // Kill the process that holds everyone up; its loss restarts it (see recover).
            self.log.push(WorldEvent::Stall {
                process: self.launcher.label(laggard),
                pid: Some(pid),
                step,
                message: message.clone(),
                remote: false,
            });
            tracing::warn!(
                "{message}: killing {} (pid {pid})",
                self.launcher.label(laggard)
            );
            self.killed_by_world.push(pid);
            // SAFETY: kill has no memory-safety preconditions.
            unsafe {
                libc::kill(pid as i32, libc::SIGKILL);
            }
            self.last_change = Instant::now();
            return Ok(None);
        }
        Ok(Some(Ending::faulted(format!("error: {message}"))))
    }

    fn stall_message(&self, rounds: &[Option<u64>]) -> String {
        let per = integrate::rounds_per_step(self.r.scenario.time.integrator);
        let describe: Vec<String> = rounds
            .iter()
            .enumerate()
            .map(|(k, rd)| {
                format!(
                    "{} at {}",
                    self.r.scenario.swarm[k].name,
                    rd.map_or_else(
                        || "—".to_string(),
                        |x| format!("round {x} (step {})", x / per)
                    )
                )
            })
            .collect();
        format!(
            "the run stalled: the monitor logged nothing for stall_timeout_ms = {} (monitor at round {}; {})",
            self.sup.stall_timeout_ms,
            self.last_next,
            describe.join(", ")
        )
    }

    /// Agent k on another host holds the run up: the world hands its swarm over and awaits a
    /// successor started there, if the restart policy allows one.
    fn remote_stall(
        &mut self,
        k: usize,
        step: u64,
        message: String,
    ) -> Result<Option<Ending>, Failure> {
        let laggard = Role::Agent(k);
        let last = self.ports.recent[k].back().map(|(h, _)| h.pid);
        self.log.push(WorldEvent::Stall {
            process: self.launcher.label(laggard),
            pid: last,
            step,
            message: message.clone(),
            remote: true,
        });
        let who = format!(
            "{} (pid {} on another host)",
            self.launcher.label(laggard),
            last.map_or_else(|| "unknown".to_string(), |p| p.to_string())
        );
        let done = self.restarts_of.get(&laggard).copied().unwrap_or(0);
        if let Some(refusal) = restart_refusal(self.sup, done) {
            return Ok(Some(Ending::faulted(format!(
                "error: {message}\n  {who} holds the run up; {refusal}, so the run stops"
            ))));
        }
        // The world cannot start a process on another host: it hands the swarm over and
        // waits for a successor started there.
        self.restarts_of.insert(laggard, done + 1);
        self.ports.hand_over(k)?;
        let deadline = Instant::now() + Duration::from_millis(self.sup.startup_timeout_ms);
        self.await_hand_over(k, done + 1, Some(deadline));
        eprintln!(
            "{message}\n  {who} holds the run up; waiting up to startup_timeout_ms = {} for its successor. On that host stop it if it still runs, then start:\n  {}",
            self.sup.startup_timeout_ms,
            self.launcher.remote_command_line(k)
        );
        Ok(None)
    }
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

/// Why the restart policy allows no further restart of a process restarted `done` times
/// already; None if it allows one.
fn restart_refusal(sup: &SupervisionSpec, done: u32) -> Option<String> {
    match sup.restart {
        RestartPolicy::Never => Some("restart = \"never\"".to_string()),
        RestartPolicy::OnFailure if done >= sup.max_restarts => Some(format!(
            "it was restarted max_restarts = {} times already",
            sup.max_restarts
        )),
        RestartPolicy::OnFailure => None,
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
