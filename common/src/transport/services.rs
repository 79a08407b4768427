//! The services of a run, each with its quality-of-service settings in one place, opened
//! from a [`Participant`] so that the domain's settings (spread over hosts or not) reach every
//! builder.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe;

use super::domain::Participant;
use super::types::{
    ClockService, EventService, InputsService, ProgressService, ScenarioService, StateService,
    StateSubscriber, Svc, TrialService,
};
use crate::error::{Context, Failure};
use crate::protocol::{Individual, InputsHeader, PeerInput, StateHeader, TrialHeader};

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

    pub fn inputs(k: usize) -> String {
        format!("lbcs/swarm/{k}/inputs")
    }

    pub fn inputs_recovery(k: usize) -> String {
        format!("lbcs/swarm/{k}/inputs-recovery")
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

/// Nodes a service admits beyond its ports' processes: a link's relay and wake-up, and dead
/// nodes not cleaned up yet.
const EXTRA_NODES: usize = 8;

/// The fewest processes a run's shared services (the clock, the progress, the scenario, the
/// inboxes) admit. A process opens some of them before it knows the run's K, asking for this
/// many; the world, which creates them, never sizes them smaller, since iceoryx2 refuses an
/// open that asks for more than the service has.
pub const MIN_PARTICIPANTS: usize = 64;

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

/// Trial checkpoints a dopri5 agent keeps in shared memory: the current trial's and the one
/// before, since a kill between the checkpoint and the state of a decision round leaves the
/// agent's last state in the previous trial.
pub const TRIAL_HISTORY: usize = 2;

impl Participant {
    /// `lbcs/swarm/<k>/state`: `[Individual]` with a [`StateHeader`]; one publisher (the agent).
    pub fn state_service(&self, k: usize, qos: StateQos) -> Result<StateService, Failure> {
        let name = names::state(k);
        self.state_builder(&name, qos)?
            .open_or_create()
            .map_err(|e| self.open_err(&name, e))
    }

    /// Swarm `k`'s state service and an agent's subscription to it. In a lockstep a peer is
    /// at most one state ahead of the one this agent awaits (it needs this agent's state to
    /// go further), and a state sent again adds one: the buffer holds a few, no more than the
    /// monitor's.
    pub fn subscribe_to_peer(
        &self,
        k: usize,
        qos: StateQos,
    ) -> Result<(StateService, StateSubscriber), Failure> {
        let service = self.state_service(k, qos)?;
        let sub = service
            .subscriber_builder()
            .buffer_size(qos.buffer().min(4))
            .create()
            .or_runtime_with(|| format!("cannot subscribe to swarm {k}"))?;
        Ok((service, sub))
    }

    /// `lbcs/swarm/<k>/recovery`: the world hands a restarted agent k the latest samples of
    /// its predecessor here (history only; same payload and header as the state).
    pub fn recovery_service(&self, k: usize, qos: StateQos) -> Result<StateService, Failure> {
        let name = names::recovery(k);
        self.state_builder(&name, qos)?
            .open_or_create()
            .map_err(|e| self.open_err(&name, e))
    }

    /// Opens an existing state service (for watchers, which must never create one).
    pub fn open_state_service(&self, k: usize, qos: StateQos) -> Result<StateService, Failure> {
        let name = names::state(k);
        self.state_builder(&name, qos)?
            .open()
            .map_err(|e| self.open_err(&name, e))
    }

    /// `lbcs/swarm/<k>/trial` (dopri5 only): `[Individual]` with a [`TrialHeader`], one sample
    /// per trial step, kept for a restarted agent (see [`TrialHeader`]).
    pub fn trial_service(&self, k: usize, qos: StateQos) -> Result<TrialService, Failure> {
        self.trial_builder(&names::trial(k), qos)
    }

    /// `lbcs/swarm/<k>/trial-recovery`: the world hands a restarted dopri5 agent its
    /// predecessor's latest trial checkpoints here, as it does the states on
    /// [`Participant::recovery_service`].
    pub fn trial_recovery_service(&self, k: usize, qos: StateQos) -> Result<TrialService, Failure> {
        self.trial_builder(&names::trial_recovery(k), qos)
    }

    /// `lbcs/swarm/<k>/inputs`: `[PeerInput]` with an [`InputsHeader`], one sample a step:
    /// the peer states agent k computed that step with (read by the monitor for
    /// `inputs.csv`; the history lets a restarted monitor read what it has not logged yet).
    pub fn inputs_service(&self, k: usize, qos: StateQos) -> Result<InputsService, Failure> {
        self.inputs_builder(&names::inputs(k), qos)
    }

    /// `lbcs/swarm/<k>/inputs-recovery`: the world hands a restarted agent its predecessor's
    /// latest records here, as it does the states; the successor publishes them again, so a
    /// monitor that restarts later still finds them.
    pub fn inputs_recovery_service(
        &self,
        k: usize,
        qos: StateQos,
    ) -> Result<InputsService, Failure> {
        self.inputs_builder(&names::inputs_recovery(k), qos)
    }

    fn inputs_builder(&self, name: &str, qos: StateQos) -> Result<InputsService, Failure> {
        let builder = self
            .node()
            .service_builder(&service_name(name)?)
            .publish_subscribe::<[PeerInput]>()
            .user_header::<InputsHeader>();
        self.with_state_qos(builder, qos)
            .open_or_create()
            .map_err(|e| self.open_err(name, e))
    }

    /// The sizes every per-swarm stream of a run has, the states' (see [`StateQos`]).
    fn with_state_qos<T, H>(
        &self,
        builder: iceoryx2::service::builder::publish_subscribe::Builder<[T], H, Svc>,
        qos: StateQos,
    ) -> iceoryx2::service::builder::publish_subscribe::Builder<[T], H, Svc>
    where
        T: std::fmt::Debug + ZeroCopySend,
        H: std::fmt::Debug + ZeroCopySend,
    {
        builder
            .max_publishers(self.publisher_slots())
            .max_subscribers(qos.max_subscribers())
            .max_nodes(qos.max_subscribers() + 4)
            .history_size(qos.history())
            .subscriber_max_buffer_size(qos.history())
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
    }

    /// `lbcs/clock`: the world's horizon and commands; history 1 so a late joiner reads it.
    pub fn clock_service(&self) -> Result<ClockService, Failure> {
        self.single_value_service(names::CLOCK)
    }

    /// `lbcs/monitor/progress`: the monitor's last logged round.
    pub fn progress_service(&self) -> Result<ProgressService, Failure> {
        self.single_value_service(names::PROGRESS)
    }

    /// `lbcs/scenario`: the resolved scenario as TOML text, published by the world, which
    /// creates the service (in a run spread over hosts `lbcs-world link` may have made it
    /// first).
    pub fn create_scenario_service(&self) -> Result<ScenarioService, Failure> {
        let builder = self.scenario_builder()?;
        if self.is_spread_over_hosts() {
            builder
                .open_or_create()
                .map_err(|e| self.open_err(names::SCENARIO, e))
        } else {
            builder
                .create()
                .map_err(|e| self.open_err(names::SCENARIO, e))
        }
    }

    /// Opens the scenario service of a running world; fails while there is none.
    pub fn open_scenario_service(&self) -> Result<ScenarioService, Failure> {
        self.scenario_builder()?
            .open()
            .map_err(|e| self.open_err(names::SCENARIO, e))
    }

    /// An inbox: many notifiers, one listener (the process it wakes).
    pub fn event_service(&self, name: &str) -> Result<EventService, Failure> {
        // A listener's drain visits every event id up to the largest (an atomic swap each) at
        // every wake-up: with iceoryx2's default of 255 that was a fifth of an agent's CPU
        // time in a K = 4 lockstep (perf). The agents' and the monitor's inboxes take only the
        // plain notification (id 0) and RESEND_EVENT.
        let id_max = if name == names::WORLD_EVENTS {
            WORLD_EVENT_ID_MAX
        } else {
            RESEND_EVENT
        };
        self.node()
            .service_builder(&service_name(name)?)
            .event()
            .event_id_max_value(id_max)
            .max_notifiers(self.participants())
            .max_listeners(self.listener_slots())
            .max_nodes(self.participants() + EXTRA_NODES)
            .open_or_create()
            .map_err(|e| self.open_err(name, e))
    }

    fn state_builder(
        &self,
        name: &str,
        qos: StateQos,
    ) -> Result<
        iceoryx2::service::builder::publish_subscribe::Builder<[Individual], StateHeader, Svc>,
        Failure,
    > {
        let builder = self
            .node()
            .service_builder(&service_name(name)?)
            .publish_subscribe::<[Individual]>()
            .user_header::<StateHeader>();
        Ok(self.with_state_qos(builder, qos))
    }

    fn trial_builder(&self, name: &str, qos: StateQos) -> Result<TrialService, Failure> {
        self.node()
            .service_builder(&service_name(name)?)
            .publish_subscribe::<[Individual]>()
            .user_header::<TrialHeader>()
            .max_publishers(self.publisher_slots())
            .max_subscribers(qos.max_subscribers())
            .max_nodes(qos.max_subscribers() + 4)
            .history_size(TRIAL_HISTORY)
            .subscriber_max_buffer_size(TRIAL_HISTORY)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| self.open_err(name, e))
    }

    fn single_value_service<T: std::fmt::Debug + ZeroCopySend>(
        &self,
        name: &str,
    ) -> Result<publish_subscribe::PortFactory<Svc, T, ()>, Failure> {
        self.node()
            .service_builder(&service_name(name)?)
            .publish_subscribe::<T>()
            .max_publishers(self.publisher_slots())
            .max_subscribers(self.participants())
            .max_nodes(self.participants() + EXTRA_NODES)
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| self.open_err(name, e))
    }

    fn scenario_builder(
        &self,
    ) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<[u8], (), Svc>, Failure>
    {
        Ok(self
            .node()
            .service_builder(&service_name(names::SCENARIO)?)
            .publish_subscribe::<[u8]>()
            .max_publishers(self.publisher_slots())
            .max_subscribers(self.participants())
            .max_nodes(self.participants() + EXTRA_NODES)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true))
    }

    /// Processes a run's shared services admit: every agent, the monitor, the world and
    /// [`EXTRA_SUBSCRIBERS`] more (watchers, a successor whose predecessor is not cleaned up
    /// yet), never fewer than [`MIN_PARTICIPANTS`].
    fn participants(&self) -> usize {
        (self.domain().swarms() + 2 + EXTRA_SUBSCRIBERS).max(MIN_PARTICIPANTS)
    }

    /// Publishers a pub-sub service admits: its one process, and in a run spread over hosts
    /// the link's relay as well (it publishes what arrives from the other hosts, and opens its
    /// publisher in every domain, also where the real publisher lives).
    fn publisher_slots(&self) -> usize {
        if self.is_spread_over_hosts() { 2 } else { 1 }
    }

    /// Listeners an inbox admits: its process and a successor not yet cleaned up after it; in
    /// a run spread over hosts also the link's relay and its wake-up (a notification is the
    /// link's cue to carry the samples that go with it to the other hosts at once).
    fn listener_slots(&self) -> usize {
        if self.is_spread_over_hosts() { 4 } else { 2 }
    }

    fn open_err(&self, name: &str, e: impl std::fmt::Debug) -> Failure {
        let what = format!("{e:?}");
        let hint = if self.is_spread_over_hosts() && what.contains("DoesNotSupportRequested") {
            "\n  fix: this host's `lbcs-world link` made the run's services for other settings: give it the world's scenario file and its --window/--integrator flags, and start it again"
        } else {
            ""
        };
        Failure::runtime(format!("cannot open service `{name}`: {what}{hint}"))
    }
}

fn service_name(name: &str) -> Result<ServiceName, Failure> {
    ServiceName::new(name).or_runtime_with(|| format!("invalid service name `{name}`"))
}
