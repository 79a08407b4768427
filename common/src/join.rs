//! Joining a run as an agent or a monitor: find the run's domain, read the resolved scenario
//! the world published, check the wire layout, and follow the world's clock.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeWaitFailure;

use crate::error::{Context, Failure, exit};
use crate::protocol::{Clock, LAYOUT_HASH, Phase};
use crate::scenario::{self, Overrides, Resolved, Source};
use crate::transport::{
    self, Bell, ClockService, Domain, EventService, Inbox, Notifier, Participant, ScenarioService,
    Svc, Wake,
};
use iceoryx2::port::subscriber::Subscriber;

/// How often a waiting process looks whether the world is still alive.
pub const LIVENESS_PERIOD: Duration = Duration::from_millis(250);

/// In a run spread over hosts, a notification relayed by the link can arrive before the
/// sample it announces (they travel on separate channels). A process that a notification
/// woke for nothing looks again this soon, then at doubling intervals up to
/// [`LIVENESS_PERIOD`].
pub const RECHECK_PERIOD: Duration = Duration::from_millis(2);

/// The timeout of a process's next wait in a run spread over hosts: after a wake by a
/// notification [`RECHECK_PERIOD`], then doubling after each timeout, up to `ceiling`.
#[derive(Debug, Clone, Copy)]
pub struct Recheck {
    next: Duration,
    ceiling: Duration,
}

impl Recheck {
    pub fn new(ceiling: Duration) -> Self {
        Recheck {
            next: ceiling,
            ceiling,
        }
    }

    pub fn timeout(&self) -> Duration {
        self.next
    }

    /// After a wait that ended with `wake`.
    pub fn after(&mut self, wake: Wake) {
        self.next = match wake {
            Wake::Event => RECHECK_PERIOD,
            _ => (self.next * 2).min(self.ceiling),
        };
    }
}

/// A wait as [`WorldLink::plan_wait`] plans it.
#[derive(Debug, Clone, Copy)]
pub struct PlannedWait {
    /// The longest the wait may sleep.
    pub timeout: Duration,
    /// Whether its timeout is the moment to check that the world still exists, rather than
    /// a time something is due.
    pub liveness: bool,
}

/// In a run spread over hosts, the world sends its clock at least this often, and a process
/// that has not seen it for the scenario's `stall_timeout_ms` takes the world for gone: no
/// node crosses a tunnel, so deadlines stand in for iceoryx2's dead-node detection.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(250);

/// In a run spread over hosts, how often a joining process says again that it is there
/// (an announcement before the link has bridged the world's inbox goes nowhere).
pub const ANNOUNCE_PERIOD: Duration = Duration::from_millis(100);

/// A process's view of the world: the clock subscription and the world's inbox.
pub struct WorldLink {
    domain: Domain,
    clock_sub: iceoryx2::port::subscriber::Subscriber<Svc, Clock, ()>,
    world_notifier: Notifier,
    /// Latest clock sample seen.
    pub clock: Clock,
    /// When the latest clock sample arrived, and how long the world may stay silent
    /// (runs spread over hosts).
    clock_seen: Instant,
    world_deadline: Duration,
    /// The next wait's timeout in a run spread over hosts.
    recheck: Recheck,
    _clock_service: ClockService,
    _world_events: EventService,
}

impl std::fmt::Debug for WorldLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldLink")
            .field("run_id", &self.domain.run_id())
            .field("clock", &self.clock)
            .finish()
    }
}

/// Opens the run of `me`'s domain, waits (up to `timeout`) for the scenario and the first
/// clock sample, and checks the layout hash (`layout_hash` replaces ours, for tests of the
/// refusal). From then on `me` opens services sized for the run's K.
pub fn join(
    me: &mut Participant,
    timeout: Duration,
    layout_hash: Option<u64>,
) -> Result<(WorldLink, Resolved), Failure> {
    let run_id = me.domain().run_id();
    let deadline = Deadline {
        at: Instant::now() + timeout,
        timeout,
        run_id,
    };
    let scenario_service = open_scenario(me, &deadline)?;
    let scenario_sub = scenario_service
        .subscriber_builder()
        .create()
        .or_runtime("cannot subscribe to the scenario")?;
    let clock_service = me.clock_service()?;
    let clock_sub = clock_service
        .subscriber_builder()
        .create()
        .or_runtime("cannot subscribe to the clock")?;
    let world_events = me.event_service(transport::names::WORLD_EVENTS)?;
    let world_notifier = me.notifier(&world_events, Bell::None)?;
    let (text, clock) = first_samples(me, &deadline, &scenario_sub, &clock_sub, &world_notifier)?;
    check_layout(run_id, &clock, layout_hash.unwrap_or(LAYOUT_HASH))?;
    let resolved = scenario::parse(
        &text,
        Source::File(format!("scenario of run {run_id}")),
        &Overrides::default(),
    )?;
    me.knows_swarms(resolved.model.swarm_count());
    Ok((
        WorldLink {
            domain: me.domain().clone(),
            clock_sub,
            world_notifier,
            clock,
            clock_seen: Instant::now(),
            world_deadline: Duration::from_millis(resolved.scenario.supervision.stall_timeout_ms)
                .max(4 * HEARTBEAT_PERIOD),
            recheck: Recheck::new(LIVENESS_PERIOD),
            _clock_service: clock_service,
            _world_events: world_events,
        },
        resolved,
    ))
}

/// How long a joining process looks for its run.
struct Deadline<'a> {
    at: Instant,
    timeout: Duration,
    run_id: &'a str,
}

impl Deadline<'_> {
    fn passed(&self) -> bool {
        Instant::now() >= self.at
    }

    fn no_run(&self) -> Failure {
        let run_id = self.run_id;
        Failure::runtime(format!(
            "error: no run `{run_id}` answered within {} ms\n  fix: start it with `lbcs-world run --run-id {run_id} --no-spawn`, or check the run id",
            self.timeout.as_millis()
        ))
    }
}

/// Sleeps `period` on the node; a termination request ends the joining.
fn pause(me: &Participant, period: Duration) -> Result<(), Failure> {
    match me.node().wait(period) {
        Err(NodeWaitFailure::TerminationRequest) => Err(Failure {
            code: exit::INTERRUPTED,
            message: "interrupted while joining".into(),
        }),
        _ => Ok(()),
    }
}

/// The world creates every service; opening (not creating) tells a missing run apart.
fn open_scenario(me: &Participant, deadline: &Deadline) -> Result<ScenarioService, Failure> {
    loop {
        match me.open_scenario_service() {
            Ok(s) => return Ok(s),
            Err(_) if !deadline.passed() => pause(me, Duration::from_millis(20))?,
            Err(_) => return Err(deadline.no_run()),
        }
    }
}

/// The scenario's text and the latest clock, once both have come. History reaches a new
/// subscriber when the publisher next updates its connections; the world does so whenever it
/// is notified while processes join.
fn first_samples(
    me: &Participant,
    deadline: &Deadline,
    scenario_sub: &Subscriber<Svc, [u8], ()>,
    clock_sub: &Subscriber<Svc, Clock, ()>,
    world: &Notifier,
) -> Result<(String, Clock), Failure> {
    let mut text: Option<String> = None;
    let mut clock: Option<Clock> = None;
    loop {
        world.notify();
        if text.is_none()
            && let Some(s) = scenario_sub
                .receive()
                .or_runtime("cannot read the scenario")?
        {
            text = Some(String::from_utf8_lossy(s.payload()).into_owned());
        }
        while let Some(c) = clock_sub.receive().or_runtime("cannot read the clock")? {
            clock = Some(*c.payload());
        }
        if let (Some(text), Some(clock)) = (&text, clock) {
            return Ok((text.clone(), clock));
        }
        if deadline.passed() {
            return Err(deadline.no_run());
        }
        pause(me, Duration::from_millis(10))?;
    }
}

/// Refuses a run whose processes speak another wire layout than `ours`.
fn check_layout(run_id: &str, clock: &Clock, ours: u64) -> Result<(), Failure> {
    if clock.layout_hash == ours {
        return Ok(());
    }
    Err(Failure::bad_input(format!(
        "error: run `{run_id}` uses wire layout {:016x} but this binary speaks {ours:016x}\n  fix: use lbcs-world, lbcs-agent and lbcs-monitor from the same build (lbcs {})",
        clock.layout_hash,
        env!("CARGO_PKG_VERSION")
    )))
}

impl WorldLink {
    /// Reads every pending clock sample; returns the latest clock.
    pub fn poll(&mut self) -> Result<Clock, Failure> {
        while let Some(c) = self
            .clock_sub
            .receive()
            .or_runtime("cannot read the clock")?
        {
            self.clock = *c.payload();
            self.clock_seen = Instant::now();
        }
        Ok(self.clock)
    }

    pub fn phase(&self) -> Phase {
        Phase::from_u32(self.clock.phase)
    }

    pub fn notify_world(&self) {
        self.world_notifier.notify();
    }

    /// Tells the world that agent k has all its ports (see [`transport::JOINED_EVENT`]).
    pub fn announce(&self, k: usize) {
        self.world_notifier
            .notify_with_id(transport::JOINED_EVENT + k);
    }

    /// Waits on `inbox` until a notification, a signal or the liveness period, and checks the
    /// outcome (see [`WorldLink::check_wake`]). In a run spread over hosts a notification that
    /// brought nothing is looked at again soon (see [`RECHECK_PERIOD`]).
    pub fn wait(
        &mut self,
        inbox: &Inbox,
        guard: &iceoryx2::waitset::WaitSetGuard<'_, '_, Svc>,
    ) -> Result<Wake, Failure> {
        self.wait_until(inbox, guard, None)
    }

    /// [`WorldLink::wait`], but no later than `until` (Unix ns) if given: a state on its
    /// link or a paced step is due then. A wake at `until` is no sign of a silent world.
    pub fn wait_until(
        &mut self,
        inbox: &Inbox,
        guard: &iceoryx2::waitset::WaitSetGuard<'_, '_, Svc>,
        until: Option<u64>,
    ) -> Result<Wake, Failure> {
        let plan = self.plan_wait(until);
        let wake = inbox.wait(guard, plan.timeout)?;
        self.after_wait(&plan, wake)
    }

    /// How long a wait until `until` (if given) may sleep, and what its timeout means.
    pub fn plan_wait(&self, until: Option<u64>) -> PlannedWait {
        let period = self.recheck.timeout();
        let left = until
            .map(|at| Duration::from_nanos(at.saturating_sub(crate::impairment::unix_now_ns())));
        match left {
            Some(left) if left < period => PlannedWait {
                timeout: left,
                liveness: false,
            },
            _ => PlannedWait {
                timeout: period,
                liveness: true,
            },
        }
    }

    /// Checks how a wait planned as `plan` ended (see [`WorldLink::check_wake`]).
    pub fn after_wait(&mut self, plan: &PlannedWait, wake: Wake) -> Result<Wake, Failure> {
        if !plan.liveness && wake == Wake::Timeout {
            return Ok(Wake::Timeout);
        }
        if plan.liveness && self.domain.is_spread_over_hosts() {
            self.recheck.after(wake);
        }
        self.check_wake(wake)?;
        Ok(wake)
    }

    /// Handles a wait's outcome shared by agents and the monitor: a timeout is the moment to
    /// check that the world still exists — by its node in the same domain, by its clock's
    /// heartbeat across hosts. A termination request is an interruption, unless the world of
    /// this host is gone: the world's death sends its children SIGTERM (its orphan guard), and
    /// they stop as from a lost world, in order, so that their ports and nodes leave the
    /// domain with them.
    pub fn check_wake(&mut self, wake: Wake) -> Result<(), Failure> {
        match wake {
            Wake::Terminate
                if self.domain.is_spread_over_hosts()
                    || self.domain.node_alive(transport::WORLD_NODE) =>
            {
                Err(Failure {
                    code: exit::INTERRUPTED,
                    message: "terminated by signal".into(),
                })
            }
            Wake::Terminate => Err(self.world_gone()),
            Wake::Timeout if self.domain.is_spread_over_hosts() => {
                self.poll()?;
                let silent = self.clock_seen.elapsed();
                if silent > self.world_deadline {
                    Err(Failure::runtime(format!(
                        "error: the world of run `{}` sent no clock for {} ms (its host, its link or the network is gone); stopping",
                        self.domain.run_id(),
                        silent.as_millis()
                    )))
                } else {
                    Ok(())
                }
            }
            Wake::Timeout if !self.domain.node_alive(transport::WORLD_NODE) => {
                Err(self.world_gone())
            }
            _ => Ok(()),
        }
    }

    fn world_gone(&self) -> Failure {
        Failure::runtime(format!(
            "error: the world of run `{}` is gone; stopping",
            self.domain.run_id()
        ))
    }
}

/// The requests of a process that rejoined a run spread over hosts for its agents' latest
/// states (see [`transport::RESEND_EVENT`]), at most one per agent every [`ANNOUNCE_PERIOD`].
#[derive(Debug)]
pub struct ResendRequests {
    asked: Instant,
}

impl Default for ResendRequests {
    fn default() -> Self {
        ResendRequests {
            asked: Instant::now(),
        }
    }
}

impl ResendRequests {
    /// Asks the agents behind `missing` (those whose state is awaited) when the period is up.
    pub fn ask<'a>(&mut self, missing: impl IntoIterator<Item = &'a Notifier>) {
        if self.asked.elapsed() < ANNOUNCE_PERIOD {
            return;
        }
        self.asked = Instant::now();
        for notifier in missing {
            notifier.notify_with_id(transport::RESEND_EVENT);
        }
    }
}
