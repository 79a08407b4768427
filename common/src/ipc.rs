//! The run's iceoryx2 domain: its configuration (a unique `global.prefix` per run), the
//! service names and their quality-of-service settings, in one place so that every process
//! opens every service with the same expectations (DESIGN §6, README "Services").

use std::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::waitset::WaitSetRunResult;

pub use crate::doorbell::Bell;
use crate::doorbell::{self, Doorbell, Sleep};
use crate::error::Failure;
use crate::model::SwarmPositions;
use crate::wire::{Clock, Individual, Progress, StateHeader, TrialHeader, fnv1a};

pub type Svc = ipc::Service;
pub type StateService = publish_subscribe::PortFactory<Svc, [Individual], StateHeader>;
pub type TrialService = publish_subscribe::PortFactory<Svc, [Individual], TrialHeader>;
pub type TrialPublisher = iceoryx2::port::publisher::Publisher<Svc, [Individual], TrialHeader>;
pub type TrialSubscriber = iceoryx2::port::subscriber::Subscriber<Svc, [Individual], TrialHeader>;
pub type ClockService = publish_subscribe::PortFactory<Svc, Clock, ()>;
pub type ProgressService = publish_subscribe::PortFactory<Svc, Progress, ()>;
pub type ScenarioService = publish_subscribe::PortFactory<Svc, [u8], ()>;
pub type EventService = event::PortFactory<Svc>;

/// Name of the world's node; agents and the monitor watch for it to know the world is alive.
pub const WORLD_NODE: &str = "lbcs-world";
pub const MONITOR_NODE: &str = "lbcs-monitor";

pub fn agent_node(k: usize) -> String {
    format!("lbcs-agent-{k}")
}

/// iceoryx2 prefix of a run: everything the run creates in /dev/shm and under iceoryx2's root
/// path starts with it. A run spread over hosts has one domain per host, each named (see
/// [`spread_over_hosts`]); the name joins the prefix so that two domains of one run can share
/// a machine (the tests do).
pub fn prefix_for(run_id: &str, domain: Option<&str>) -> String {
    let hash = fnv1a(run_id.as_bytes());
    match domain {
        None => format!("lbcs_{hash:016x}_"),
        Some(d) => format!("lbcs_{hash:016x}_{d}_"),
    }
}

/// The iceoryx2 configuration of a run's domain: the defaults with the domain's prefix.
pub fn config_for(run_id: &str, domain: Option<&str>) -> Result<Config, Failure> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(prefix_for(run_id, domain).as_bytes()).map_err(|e| {
        Failure::bad_input(format!(
            "error: run id `{run_id}` gives no valid iceoryx2 prefix: {e:?}"
        ))
    })?;
    cfg.defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_CONNECTIONS;
    Ok(cfg)
}

/// Connections a subscriber keeps after their publisher left, until it has read what they
/// still hold. A state service has one publisher, so each is a restart of its agent that the
/// subscriber has not read past yet; the supervision restarts an agent only once it is found
/// dead, and its successor publishes only after its start-up, so a live subscriber reads in
/// between (a lost state would not pass unseen: `receive_label` refuses a gap). Beyond this
/// many, iceoryx2 first drops connections with nothing left to read. Its default of 128 made
/// every `receive` scan 129 slots: at 8 individuals an eighth of a bench peer's instructions
/// a round (callgrind: 4,190 → 3,700, of which `receive_label` 1,315 → 802).
pub const EXPIRED_CONNECTIONS: usize = 8;

/// Checks a domain name given with `--domain`.
pub fn validate_domain(domain: &str) -> Result<(), Failure> {
    let ok = !domain.is_empty()
        && domain.len() <= 16
        && domain
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit());
    if ok {
        Ok(())
    } else {
        Err(Failure::bad_input(format!(
            "error: flag `--domain`: `{domain}` is not a domain name\n  fix: use 1 to 16 characters from a-z 0-9, one name per host (for example `a`, `b`)"
        )))
    }
}

static SPREAD: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Marks this process as part of a run spread over several iceoryx2 domains (one per host)
/// that `lbcs-world link` joins. Every process of such a run must say so before it opens a
/// service (`--domain`): the tunnel needs a publisher slot of its own on every service, no
/// node crosses a tunnel (liveness goes by deadlines), and no history crosses either
/// (joining goes by announcements).
pub fn set_spread_over_hosts() {
    SPREAD.store(true, std::sync::atomic::Ordering::Relaxed);
}

pub fn spread_over_hosts() -> bool {
    SPREAD.load(std::sync::atomic::Ordering::Relaxed)
}

/// Publishers a pub-sub service admits: its one process, and in a run spread over hosts the
/// link's relay as well (it publishes what arrives from the other hosts, and opens its
/// publisher in every domain, also where the real publisher lives).
fn publisher_slots() -> usize {
    if spread_over_hosts() { 2 } else { 1 }
}

/// Custom event id with which agent k tells the world's inbox that it has all its ports
/// ([`JOINED_EVENT`] + k): in a run spread over hosts the world cannot count a remote
/// agent's ports, which live in another domain.
pub const JOINED_EVENT: usize = 2;

/// Custom event id with which a process that joined a run in progress asks an agent to send
/// its latest state again. A link's publisher delivers its history to a new subscriber only
/// when it next sends, so across hosts a successor would otherwise never get the states that
/// its peers published before it subscribed (see [`Inbox::take_resend_request`]).
pub const RESEND_EVENT: usize = 1;

/// Largest event id of the world's inbox (iceoryx2's default): room for [`JOINED_EVENT`] + k
/// for far more swarms than a run can have nodes for.
const WORLD_EVENT_ID_MAX: usize = 255;

/// The requests of a process that rejoined a run spread over hosts for its agents' latest
/// states (see [`RESEND_EVENT`]), at most one per agent every
/// [`ANNOUNCE_PERIOD`](crate::join::ANNOUNCE_PERIOD).
#[derive(Debug)]
pub struct ResendRequests {
    asked: std::time::Instant,
}

impl Default for ResendRequests {
    fn default() -> Self {
        ResendRequests {
            asked: std::time::Instant::now(),
        }
    }
}

impl ResendRequests {
    /// Asks the agents behind `missing` (those whose state is awaited) when the period is up.
    pub fn ask<'a>(&mut self, missing: impl IntoIterator<Item = &'a Notifier>) {
        if self.asked.elapsed() < crate::join::ANNOUNCE_PERIOD {
            return;
        }
        self.asked = std::time::Instant::now();
        for notifier in missing {
            notifier.notify_with_id(RESEND_EVENT);
        }
    }
}

/// Checks a run id given on the command line.
pub fn validate_run_id(run_id: &str) -> Result<(), Failure> {
    let ok = !run_id.is_empty()
        && run_id.len() <= 96
        && run_id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if ok {
        Ok(())
    } else {
        Err(Failure::bad_input(format!(
            "error: flag `--run`/`--run-id`: `{run_id}` is not a run id\n  fix: use 1 to 96 characters from A-Z a-z 0-9 _ - ."
        )))
    }
}

pub mod names {
    pub const SCENARIO: &str = "lbcs/scenario";
    pub const CLOCK: &str = "lbcs/clock";
    pub const PROGRESS: &str = "lbcs/monitor/progress";
    pub const WORLD_EVENTS: &str = "lbcs/events/world";
    pub const MONITOR_EVENTS: &str = "lbcs/events/monitor";

    pub fn state(k: usize) -> String {
        format!("lbcs/swarm/{k}/state")
    }

    pub fn recovery(k: usize) -> String {
        format!("lbcs/swarm/{k}/recovery")
    }

    pub fn trial(k: usize) -> String {
        format!("lbcs/swarm/{k}/trial")
    }

    pub fn trial_recovery(k: usize) -> String {
        format!("lbcs/swarm/{k}/trial-recovery")
    }

    pub fn agent_events(k: usize) -> String {
        format!("lbcs/events/agent/{k}")
    }
}

/// Subscribers a state service admits beyond the run's own (K − 1 peers, the monitor and the
/// world): watchers, the Python client, a restarted process whose dead predecessor is not yet
/// cleaned up.
pub const EXTRA_SUBSCRIBERS: usize = 8;

/// Sizes of a run's state services, derived from K, the window and the stage count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateQos {
    pub swarms: usize,
    pub window: usize,
    pub rounds_per_step: usize,
}

impl StateQos {
    pub fn of(r: &crate::scenario::Resolved) -> Self {
        StateQos {
            swarms: r.model.swarm_count(),
            window: r.scenario.lockstep.window as usize,
            rounds_per_step: crate::integrate::rounds_per_step(r.scenario.time.integrator) as usize,
        }
    }

    /// Unlogged samples a monitor may hold: the window bounds it; two more for the label in
    /// flight and the one being read.
    pub fn buffer(&self) -> usize {
        self.window + 2
    }

    /// Samples a process that (re)joins finds in shared memory: a restarted monitor resumes
    /// up to a window behind the agents and re-logs its last step; a restarted agent rebuilds
    /// its step from the step's start. The world keeps this many of every swarm to hand them
    /// to a restarted agent.
    pub fn history(&self) -> usize {
        self.window + self.rounds_per_step + 2
    }

    pub fn max_subscribers(&self) -> usize {
        self.swarms + 1 + EXTRA_SUBSCRIBERS
    }
}

fn service_name(name: &str) -> Result<ServiceName, Failure> {
    ServiceName::new(name)
        .map_err(|e| Failure::runtime(format!("invalid service name `{name}`: {e:?}")))
}

fn open_err(name: &str, e: impl std::fmt::Debug) -> Failure {
    let what = format!("{e:?}");
    let hint = if spread_over_hosts() && what.contains("DoesNotSupportRequested") {
        "\n  fix: this host's `lbcs-world link` made the run's services for other settings: give it the world's scenario file and its --window/--integrator flags, and start it again"
    } else {
        ""
    };
    Failure::runtime(format!("cannot open service `{name}`: {what}{hint}"))
}

/// `lbcs/swarm/<k>/state`: `[Individual]` with a [`StateHeader`]; one publisher (the agent).
pub fn state_service(node: &Node<Svc>, k: usize, qos: StateQos) -> Result<StateService, Failure> {
    let name = names::state(k);
    state_builder(node, &name, qos)?
        .open_or_create()
        .map_err(|e| open_err(&name, e))
}

/// `lbcs/swarm/<k>/recovery`: the world hands a restarted agent k the latest samples of its
/// predecessor here (history only; same payload and header as the state).
pub fn recovery_service(
    node: &Node<Svc>,
    k: usize,
    qos: StateQos,
) -> Result<StateService, Failure> {
    let name = names::recovery(k);
    state_builder(node, &name, qos)?
        .open_or_create()
        .map_err(|e| open_err(&name, e))
}

/// Trial checkpoints a dopri5 agent keeps in shared memory: the current trial's and the one
/// before, since a kill between the checkpoint and the state of a decision round leaves the
/// agent's last state in the previous trial.
pub const TRIAL_HISTORY: usize = 2;

/// `lbcs/swarm/<k>/trial` (dopri5 only): `[Individual]` with a [`TrialHeader`], one sample per
/// trial step, kept for a restarted agent (see [`TrialHeader`]).
pub fn trial_service(node: &Node<Svc>, k: usize, qos: StateQos) -> Result<TrialService, Failure> {
    trial_builder(node, &names::trial(k), qos)
}

/// `lbcs/swarm/<k>/trial-recovery`: the world hands a restarted dopri5 agent its
/// predecessor's latest trial checkpoints here, as it does the states on
/// [`recovery_service`].
pub fn trial_recovery_service(
    node: &Node<Svc>,
    k: usize,
    qos: StateQos,
) -> Result<TrialService, Failure> {
    trial_builder(node, &names::trial_recovery(k), qos)
}

fn trial_builder(node: &Node<Svc>, name: &str, qos: StateQos) -> Result<TrialService, Failure> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[Individual]>()
        .user_header::<TrialHeader>()
        .max_publishers(publisher_slots())
        .max_subscribers(qos.max_subscribers())
        .max_nodes(qos.max_subscribers() + 4)
        .history_size(TRIAL_HISTORY)
        .subscriber_max_buffer_size(TRIAL_HISTORY)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| open_err(name, e))
}

/// Opens an existing state service (for watchers, which must never create one).
pub fn open_state_service(
    node: &Node<Svc>,
    k: usize,
    qos: StateQos,
) -> Result<StateService, Failure> {
    let name = names::state(k);
    state_builder(node, &name, qos)?
        .open()
        .map_err(|e| open_err(&name, e))
}

fn state_builder(
    node: &Node<Svc>,
    name: &str,
    qos: StateQos,
) -> Result<
    iceoryx2::service::builder::publish_subscribe::Builder<[Individual], StateHeader, Svc>,
    Failure,
> {
    Ok(node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<[Individual]>()
        .user_header::<StateHeader>()
        .max_publishers(publisher_slots())
        .max_subscribers(qos.max_subscribers())
        .max_nodes(qos.max_subscribers() + 4)
        .history_size(qos.history())
        .subscriber_max_buffer_size(qos.history())
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true))
}

fn single_value_service<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<Svc>,
    name: &str,
) -> Result<publish_subscribe::PortFactory<Svc, T, ()>, Failure> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(publisher_slots())
        .max_subscribers(64)
        .max_nodes(72)
        .history_size(1)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| open_err(name, e))
}

/// `lbcs/clock`: the world's horizon and commands; history 1 so a late joiner reads it.
pub fn clock_service(node: &Node<Svc>) -> Result<ClockService, Failure> {
    single_value_service(node, names::CLOCK)
}

/// `lbcs/monitor/progress`: the monitor's last logged round.
pub fn progress_service(node: &Node<Svc>) -> Result<ProgressService, Failure> {
    single_value_service(node, names::PROGRESS)
}

/// `lbcs/scenario`: the resolved scenario as TOML text, published by the world, which
/// creates the service (in a run spread over hosts `lbcs-world link` may have made it first).
pub fn create_scenario_service(node: &Node<Svc>) -> Result<ScenarioService, Failure> {
    let builder = scenario_builder(node)?;
    if spread_over_hosts() {
        builder
            .open_or_create()
            .map_err(|e| open_err(names::SCENARIO, e))
    } else {
        builder.create().map_err(|e| open_err(names::SCENARIO, e))
    }
}

/// Opens the scenario service of a running world; fails while there is none.
pub fn open_scenario_service(node: &Node<Svc>) -> Result<ScenarioService, Failure> {
    scenario_builder(node)?
        .open()
        .map_err(|e| open_err(names::SCENARIO, e))
}

fn scenario_builder(
    node: &Node<Svc>,
) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<[u8], (), Svc>, Failure> {
    Ok(node
        .service_builder(&service_name(names::SCENARIO)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(publisher_slots())
        .max_subscribers(64)
        .max_nodes(72)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true))
}

/// Listeners an inbox admits: its process and a successor not yet cleaned up after it; in
/// a run spread over hosts also the link's relay and its wake-up (a notification is the
/// link's cue to carry the samples that go with it to the other hosts at once).
fn listener_slots() -> usize {
    if spread_over_hosts() { 4 } else { 2 }
}

/// An inbox: many notifiers, one listener (the process it wakes).
pub fn event_service(node: &Node<Svc>, name: &str) -> Result<EventService, Failure> {
    // A listener's drain visits every event id up to the largest (an atomic swap each) at
    // every wake-up: with iceoryx2's default of 255 that was a fifth of an agent's CPU time in
    // a K = 4 lockstep (perf). The agents' and the monitor's inboxes take only the plain
    // notification (id 0) and RESEND_EVENT.
    let id_max = if name == names::WORLD_EVENTS {
        WORLD_EVENT_ID_MAX
    } else {
        RESEND_EVENT
    };
    node.service_builder(&service_name(name)?)
        .event()
        .event_id_max_value(id_max)
        .max_notifiers(64)
        .max_listeners(listener_slots())
        .max_nodes(72)
        .open_or_create()
        .map_err(|e| open_err(name, e))
}

/// Installs iceoryx2's handling of SIGINT and SIGTERM now (it turns them into a termination
/// request that waits report) rather than at the first wait: for a process that may take a
/// while before it waits (`lbcs-world link` opening its Zenoh session).
pub fn catch_termination_signals() {
    // Installs the handler as a side effect; no signal can be pending this early.
    let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
}

/// Creates a node in the run's domain. iceoryx2's own handling of SIGINT/SIGTERM stays on:
/// waits report a termination request, which every process turns into an orderly stop.
pub fn node(cfg: &Config, name: &str) -> Result<Node<Svc>, Failure> {
    let node_name =
        NodeName::new(name).map_err(|e| Failure::runtime(format!("node name `{name}`: {e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(cfg)
        .create::<Svc>()
        .map_err(|e| Failure::runtime(format!("cannot create iceoryx2 node `{name}`: {e:?}")))
}

/// Whether a live node of that name exists in the domain (dead ones are cleaned up on the way).
pub fn node_alive(cfg: &Config, name: &str) -> bool {
    let mut alive = false;
    let _ = Node::<Svc>::list(cfg, |state| {
        match state {
            NodeState::Alive(view) => {
                if view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str() == name)
                {
                    alive = true;
                    return CallbackProgression::Stop;
                }
            }
            NodeState::Dead(view) => {
                let _ = view.try_remove_stale_resources();
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    });
    alive
}

/// Removes the stale resources of every dead node of the domain; returns how many it removed.
pub fn cleanup_dead_nodes(cfg: &Config) -> usize {
    let mut removed = 0;
    let _ = Node::<Svc>::list(cfg, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// What a wait ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// A notification arrived (or a signal such as SIGCONT interrupted the wait): look again.
    Event,
    Timeout,
    /// SIGINT or SIGTERM.
    Terminate,
}

/// One process's inbox: a listener on its event service inside a WaitSet, so that signals
/// are told apart (termination versus mere interruption), or its doorbell where the run has
/// doorbells (see [`crate::doorbell`]).
pub struct Inbox {
    listener: iceoryx2::port::listener::Listener<Svc>,
    waitset: WaitSet<Svc>,
    bell: Option<&'static Doorbell>,
    /// The doorbell's rings when the last wait returned: what its caller has looked at.
    seen: std::cell::Cell<u32>,
    /// Agents that announced themselves ([`JOINED_EVENT`] + k) since the last look.
    announced: std::cell::RefCell<Vec<usize>>,
    /// Someone asked for the latest state again ([`RESEND_EVENT`]) since the last look.
    resend_requested: std::cell::Cell<bool>,
    /// Waits that went to sleep in the kernel (see [`Inbox::sleeps`]).
    sleeps: std::cell::Cell<u64>,
}

impl std::fmt::Debug for Inbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Inbox")
    }
}

impl Inbox {
    /// The inbox of `bell`'s owner on its event service.
    pub fn new(service: &EventService, bell: Bell) -> Result<Self, Failure> {
        // Sleeping on a doorbell, only the handler's EINTR reports a termination request.
        catch_termination_signals();
        let bell = bell_of(bell)?;
        let listener = service
            .listener_builder()
            .create()
            .map_err(|e| Failure::runtime(format!("cannot create listener: {e:?}")))?;
        let waitset = WaitSetBuilder::new()
            .create::<Svc>()
            .map_err(|e| Failure::runtime(format!("cannot create waitset: {e:?}")))?;
        Ok(Inbox {
            listener,
            waitset,
            bell,
            seen: std::cell::Cell::new(bell.map_or(0, Doorbell::rings)),
            announced: Default::default(),
            resend_requested: Default::default(),
            sleeps: Default::default(),
        })
    }

    /// Attaches the listener to the WaitSet; keep the guard for as long as you wait.
    pub fn attach(&self) -> Result<WaitSetGuard<'_, '_, Svc>, Failure> {
        self.waitset
            .attach_notification(&self.listener)
            .map_err(|e| Failure::runtime(format!("cannot attach listener: {e:?}")))
    }

    /// Attaches another file descriptor to the WaitSet: its readiness ends a wait (as
    /// [`Wake::Timeout`]; the owner looks at it then). Keep the guard while you wait.
    pub fn attach_fd<'a>(
        &'a self,
        fd: &'a WatchedFd,
    ) -> Result<WaitSetGuard<'a, 'a, Svc>, Failure> {
        self.waitset
            .attach_notification(fd)
            .map_err(|e| Failure::runtime(format!("cannot attach a file descriptor: {e:?}")))
    }

    /// Waits up to `timeout` for a notification and drains every pending one.
    pub fn wait(
        &self,
        guard: &WaitSetGuard<'_, '_, Svc>,
        timeout: Duration,
    ) -> Result<Wake, Failure> {
        if let Some(bell) = self.bell {
            return self.wait_on_bell(bell, timeout);
        }
        // Pending notifications first: no syscall into the reactor when work is waiting. A
        // process that always finds some would then never see a termination request, which
        // only the WaitSet reports: look for one here as well.
        if self.drain()? {
            if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
                return Ok(Wake::Terminate);
            }
            return Ok(Wake::Event);
        }
        let mut woke = false;
        self.sleeps.set(self.sleeps.get() + 1);
        let result = self
            .waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(guard) {
                        woke = true;
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(|e| Failure::runtime(format!("wait failed: {e:?}")))?;
        self.drain()?;
        Ok(match result {
            WaitSetRunResult::TerminationRequest => Wake::Terminate,
            WaitSetRunResult::Interrupt => Wake::Event,
            _ if woke => Wake::Event,
            _ => Wake::Timeout,
        })
    }

    fn wait_on_bell(&self, bell: &Doorbell, timeout: Duration) -> Result<Wake, Failure> {
        let terminating = iceoryx2_bb_posix::signal::SignalHandler::termination_requested;
        let seen = self.seen.get();
        let mut rings = bell.rings();
        let slept = if rings != seen {
            // Rung since the caller last looked: no sleep.
            Sleep::Rung
        } else if terminating() {
            return Ok(Wake::Terminate);
        } else {
            self.sleeps.set(self.sleeps.get() + 1);
            let slept = bell.wait(seen, timeout);
            rings = bell.rings();
            slept
        };
        // Whatever rang before this read was published before it, so the caller sees it.
        self.seen.set(rings);
        if bell.take_with_id() || slept == Sleep::TimedOut {
            // Notifications with an id come through the listener; at a timeout it is read in
            // any case, so that nothing sent to it could wait longer than that.
            self.drain()?;
        }
        if terminating() {
            return Ok(Wake::Terminate);
        }
        Ok(match slept {
            Sleep::TimedOut if rings == seen => Wake::Timeout,
            _ => Wake::Event,
        })
    }

    /// How many waits so far went to sleep in the kernel rather than finding a notification
    /// pending: the bench tells the rounds that slept from those that did not by it.
    pub fn sleeps(&self) -> u64 {
        self.sleeps.get()
    }

    /// The swarms whose agents announced themselves since the last call (see
    /// [`JOINED_EVENT`]).
    pub fn take_announced(&self) -> Vec<usize> {
        std::mem::take(&mut *self.announced.borrow_mut())
    }

    /// Whether a process asked for the latest state again since the last call (see
    /// [`RESEND_EVENT`]).
    pub fn take_resend_request(&self) -> bool {
        self.resend_requested.replace(false)
    }

    /// Consumes pending notifications; true if there were any.
    fn drain(&self) -> Result<bool, Failure> {
        let mut any = false;
        let mut announced = self.announced.borrow_mut();
        self.listener
            .try_wait(|id| {
                any = true;
                let id = id.id.as_value();
                if id == RESEND_EVENT {
                    self.resend_requested.set(true);
                } else if let Some(k) = id.checked_sub(JOINED_EVENT)
                    && !announced.contains(&k)
                {
                    announced.push(k);
                }
            })
            .map_err(|e| Failure::runtime(format!("listener failed: {e:?}")))?;
        Ok(any)
    }
}

/// A file descriptor of this process that an [`Inbox`] can watch (see [`Inbox::attach_fd`]).
#[derive(Debug)]
pub struct WatchedFd(iceoryx2_bb_posix::file_descriptor::FileDescriptor);

impl WatchedFd {
    /// Takes ownership of `fd` (closed on drop); None if it is not an open descriptor.
    pub fn new(fd: i32) -> Option<Self> {
        iceoryx2_bb_posix::file_descriptor::FileDescriptor::new(fd).map(WatchedFd)
    }

    pub fn raw(&self) -> i32 {
        // SAFETY: the descriptor stays owned by self; callers only read from it.
        unsafe { self.0.native_handle() }
    }
}

impl iceoryx2_bb_posix::file_descriptor::FileDescriptorBased for WatchedFd {
    fn file_descriptor(&self) -> &iceoryx2_bb_posix::file_descriptor::FileDescriptor {
        &self.0
    }
}

impl iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing for WatchedFd {}

/// A notifier for the inbox of `to` (its event service): it rings the inbox's doorbell if the
/// run has doorbells, else it notifies through iceoryx2 (see [`crate::doorbell`]).
pub fn notifier(service: &EventService, to: Bell) -> Result<Notifier, Failure> {
    let port = service
        .notifier_builder()
        .create()
        .map_err(|e| Failure::runtime(format!("cannot create notifier: {e:?}")))?;
    Ok(Notifier {
        port,
        bell: bell_of(to)?,
    })
}

/// The doorbell of an inbox, if its run has doorbells; never across hosts, where the tunnel
/// carries iceoryx2's notifications only.
fn bell_of(bell: Bell) -> Result<Option<&'static Doorbell>, Failure> {
    if spread_over_hosts() {
        return Ok(None);
    }
    doorbell::of(bell)
}

/// Wakes another process's inbox.
pub struct Notifier {
    port: iceoryx2::port::notifier::Notifier<Svc>,
    bell: Option<&'static Doorbell>,
}

impl std::fmt::Debug for Notifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.bell.is_some() {
            "Notifier(doorbell)"
        } else {
            "Notifier(iceoryx2)"
        })
    }
}

impl Notifier {
    /// "Look again": the inbox's owner re-reads what it waits for.
    pub fn notify(&self) {
        match self.bell {
            Some(bell) => bell.ring(),
            None => {
                // A failed notification (its listener is gone) is noticed by the supervision.
                let _ = self.port.notify();
            }
        }
    }

    /// A notification with event id `id` ([`RESEND_EVENT`], [`JOINED_EVENT`] + k).
    pub fn notify_with_id(&self, id: usize) {
        let _ = self.port.notify_with_custom_event_id(EventId::new(id));
        if let Some(bell) = self.bell {
            bell.ring_with_id();
        }
    }
}

pub type StateSubscriber = iceoryx2::port::subscriber::Subscriber<Svc, [Individual], StateHeader>;

/// Publishes a copy of a sample taken from shared memory earlier (history handed over to a
/// successor, a state published again); `what` names it in errors.
pub fn send_copy<H: std::fmt::Debug + ZeroCopySend + Copy + Default>(
    publisher: &iceoryx2::port::publisher::Publisher<Svc, [Individual], H>,
    header: &H,
    payload: &[Individual],
    what: &str,
) -> Result<(), Failure> {
    let sample = publisher
        .loan_slice_uninit(payload.len())
        .map_err(|e| Failure::runtime(format!("cannot loan a sample for {what}: {e:?}")))?;
    let mut sample = sample.write_from_slice(payload);
    *sample.user_header_mut() = *header;
    sample
        .send()
        .map_err(|e| Failure::runtime(format!("cannot publish {what}: {e:?}")))?;
    Ok(())
}

/// A sample header that carries the round it is labelled with.
pub trait Labelled {
    fn round(&self) -> u64;
}

impl Labelled for StateHeader {
    fn round(&self) -> u64 {
        self.round
    }
}

impl Labelled for TrialHeader {
    fn round(&self) -> u64 {
        self.round
    }
}

/// Moves what `sub` holds into `ring`, which keeps the latest `capacity` samples (header and
/// a copy of the payload). A sample labelled no later than the ring's latest is a copy sent
/// again (see [`RESEND_EVENT`]) and is left out: copies must not push out older samples.
pub fn drain_into<H: std::fmt::Debug + ZeroCopySend + Copy + Labelled>(
    sub: &iceoryx2::port::subscriber::Subscriber<Svc, [Individual], H>,
    ring: &mut std::collections::VecDeque<(H, Vec<Individual>)>,
    capacity: usize,
) {
    while let Ok(Some(s)) = sub.receive() {
        if ring
            .back()
            .is_some_and(|(h, _)| h.round() >= s.user_header().round())
        {
            continue;
        }
        if ring.len() == capacity {
            ring.pop_front();
        }
        ring.push_back((*s.user_header(), s.payload().to_vec()));
    }
}

/// Reads swarm k's samples up to the one labelled `label`, copying its positions into `into`
/// when given. Older samples (history) are skipped; later ones stay queued in shared memory for
/// the next call. Returns None while the sample has not arrived, else its header; a later label first means a
/// sample was lost, which the protocol's buffer sizes rule out.
pub fn receive_label(
    sub: &StateSubscriber,
    k: usize,
    label: u64,
    into: Option<&mut SwarmPositions>,
) -> Result<Option<StateHeader>, Failure> {
    receive_label_with(sub, k, label, |_, payload| {
        if let Some(into) = into {
            positions_from(payload, into);
        }
    })
}

/// A loaned state sample before its payload is written, and after.
pub type StateSampleUninit = iceoryx2::sample_mut_uninit::SampleMutUninit<
    Svc,
    [std::mem::MaybeUninit<Individual>],
    StateHeader,
>;
pub type StateSample = iceoryx2::sample_mut::SampleMut<Svc, [Individual], StateHeader>;

/// Writes positions and velocities into a loaned state sample, interleaved, in one pass over
/// plain slices (an indexed closure left the loop scalar and bounds-checked).
pub fn write_state(
    mut sample: StateSampleUninit,
    pos: &SwarmPositions,
    vel: &SwarmPositions,
) -> Result<StateSample, Failure> {
    let out = sample.payload_mut();
    let n = out.len();
    if [pos.xs.len(), pos.ys.len(), vel.xs.len(), vel.ys.len()] != [n; 4] {
        return Err(Failure::runtime(format!(
            "a state of {n} individuals cannot take {} positions and {} velocities",
            pos.xs.len(),
            vel.xs.len()
        )));
    }
    let inputs = pos.xs.iter().zip(&pos.ys).zip(&vel.xs).zip(&vel.ys);
    let base = out.as_ptr();
    for (i, (o, (((&x, &y), &vx), &vy))) in out.iter_mut().zip(inputs).enumerate() {
        if i % PER_LINE == 0 && i + PREFETCH_AHEAD < n {
            // SAFETY: the index is inside the payload.
            prefetch::<FOR_WRITE>(unsafe { base.add(i + PREFETCH_AHEAD) }.cast());
        }
        o.write(Individual { x, y, vx, vy });
    }
    // SAFETY: the loop wrote every one of the n elements: all four inputs have n.
    Ok(unsafe { sample.assume_init() })
}

/// How far ahead of the copy loops the cache lines of a state are asked for: 256 individuals,
/// 8 KiB. A state the size of the cache is written into lines that the peer read last, and
/// each store must first take its line back; with the hardware alone those requests wait in
/// the store buffer and restart at every 4 KiB page. Asked for this far ahead, the bare
/// round at 65,536 individuals per swarm went from 500–560 µs to 290–300 µs (alternating
/// runs of the bench's peers; 64 ahead gained half of that, 512 no more).
const PREFETCH_AHEAD: usize = 256;
/// Individuals per 64-byte cache line: one request per line.
const PER_LINE: usize = 64 / std::mem::size_of::<Individual>();

/// Prefetch hints (x86's `_MM_HINT_ET0`, PREFETCHW, and `_MM_HINT_T0`).
const FOR_WRITE: i32 = 7;
const FOR_READ: i32 = 3;
#[cfg(target_arch = "x86_64")]
const _: () = assert!(
    FOR_WRITE == std::arch::x86_64::_MM_HINT_ET0 && FOR_READ == std::arch::x86_64::_MM_HINT_T0
);

/// Asks for the cache line at `p` (a hint only; none where the architecture has none).
#[inline(always)]
fn prefetch<const HINT: i32>(p: *const Individual) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and does not change memory.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<HINT>(p.cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Copies the positions out of a state's payload (see [`columns_from`]).
pub fn positions_from(payload: &[Individual], into: &mut SwarmPositions) {
    columns_from(payload, into, |p| (p.x, p.y));
}

/// Copies the velocities out of a state's payload (see [`columns_from`]).
pub fn velocities_from(payload: &[Individual], into: &mut SwarmPositions) {
    columns_from(payload, into, |p| (p.vx, p.vy));
}

/// Copies two columns of a state's payload into `into`, in one pass: a large state does not
/// fit in the cache, and a pass per column read it from memory twice.
fn columns_from(
    payload: &[Individual],
    into: &mut SwarmPositions,
    pick: impl Fn(&Individual) -> (f64, f64),
) {
    let n = payload.len();
    into.xs.resize(n, 0.0);
    into.ys.resize(n, 0.0);
    let columns = into.xs.iter_mut().zip(into.ys.iter_mut());
    for (i, ((x, y), p)) in columns.zip(payload).enumerate() {
        if i % PER_LINE == 0 && i + PREFETCH_AHEAD < n {
            prefetch::<FOR_READ>(&payload[i + PREFETCH_AHEAD]);
        }
        (*x, *y) = pick(p);
    }
}

/// [`receive_label`] that hands the sample's header and payload to `read` (called at most
/// once, only for the sample labelled `label`) instead of copying the positions.
pub fn receive_label_with(
    sub: &StateSubscriber,
    k: usize,
    label: u64,
    read: impl FnOnce(&StateHeader, &[Individual]),
) -> Result<Option<StateHeader>, Failure> {
    loop {
        let Some(sample) = sub
            .receive()
            .map_err(|e| Failure::runtime(format!("cannot read swarm {k}: {e:?}")))?
        else {
            return Ok(None);
        };
        let round = sample.user_header().round;
        if round < label {
            continue;
        }
        if round > label {
            return Err(Failure::runtime(format!(
                "error: swarm {k} published state {round} while state {label} was awaited: a state was lost"
            )));
        }
        read(sample.user_header(), sample.payload());
        return Ok(Some(*sample.user_header()));
    }
}
