//! The world's ports in the run's domain: it publishes the scenario and the clock, follows
//! the monitor's progress and every swarm's states (and dopri5 trials), republishes them for a
//! successor (the hand-over), and wakes the agents and the monitor.

use std::collections::VecDeque;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;
use lbcs::error::{Context, Failure};
use lbcs::integrate;
use lbcs::integrate::Integrator;
use lbcs::protocol::{
    Clock, Individual, InputsHeader, LAYOUT_HASH, PeerInput, Phase, Progress, StateHeader,
    TrialHeader,
};
use lbcs::scenario::Resolved;
use lbcs::transport::{self, Participant, StateQos, Svc};

type Publisher<T> = iceoryx2::port::publisher::Publisher<Svc, T, ()>;
/// A publisher of `[T]` samples with an `H` header.
type SlicePublisher<T, H> = iceoryx2::port::publisher::Publisher<Svc, [T], H>;

pub struct WorldPorts {
    /// Subscribers each state service has once every process connected.
    subscribers_when_connected: usize,
    pub node: Participant,
    clock_pub: Publisher<Clock>,
    scenario_pub: Publisher<[u8]>,
    progress_sub: iceoryx2::port::subscriber::Subscriber<Svc, Progress, ()>,
    state_subs: Vec<transport::StateSubscriber>,
    states: Vec<transport::StateService>,
    /// The latest samples of every swarm, taken from `state_subs` only when an agent is lost
    /// or stalls, for its successor (see [`WorldPorts::hand_over`]).
    pub recent: Vec<VecDeque<(StateHeader, Vec<Individual>)>>,
    /// Every swarm's `lbcs/swarm/<k>/recovery`, made at its first hand-over.
    recovery: Vec<OnFirstHandOver<Individual, StateHeader>>,
    qos: StateQos,
    counts: Vec<usize>,
    /// dopri5: every swarm's trial checkpoints, handed over like the states.
    trials: Vec<TrialLink>,
    /// Every swarm's records of what its steps used, handed over like the states.
    records: Vec<RecordLink>,
    progress_service: transport::ProgressService,
    wake: Vec<transport::Notifier>,
    _services: Vec<transport::EventService>,
    _clock_service: transport::ClockService,
    _scenario_service: transport::ScenarioService,
    pub clock: Clock,
    /// The scenario as published, and when the clock was last sent: a run spread over hosts
    /// gets them again (no history crosses a link; the clock doubles as the heartbeat).
    scenario_text: String,
    pub clock_sent: Instant,
}

/// A hand-over service of `[T]` samples with an `H` header and its publisher, made at the
/// first hand-over of its swarm: a run that loses no agent never makes them, and a start-up
/// of K agents creates 2K services fewer (3K for dopri5), each a file in iceoryx2's root path
/// and a node tag per process.
struct OnFirstHandOver<
    T: std::fmt::Debug + ZeroCopySend + 'static,
    H: std::fmt::Debug + ZeroCopySend,
> {
    made: Option<Publishing<T, H>>,
}

/// A publisher and the service it publishes on (dropped after it).
struct Publishing<T: std::fmt::Debug + ZeroCopySend + 'static, H: std::fmt::Debug + ZeroCopySend> {
    publisher: SlicePublisher<T, H>,
    _service: PubSubService<Svc, [T], H>,
}

impl<T, H> OnFirstHandOver<T, H>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
    H: std::fmt::Debug + ZeroCopySend,
{
    fn new() -> Self {
        OnFirstHandOver { made: None }
    }

    /// The publisher of samples of up to `len` elements on the service `open` opens, made the
    /// first time; `what` names it in errors.
    fn publisher(
        &mut self,
        open: impl FnOnce() -> Result<PubSubService<Svc, [T], H>, Failure>,
        len: usize,
        what: &str,
    ) -> Result<&SlicePublisher<T, H>, Failure> {
        let made = match self.made.take() {
            Some(made) => made,
            None => {
                let service = open()?;
                let publisher = service
                    .publisher_builder()
                    .initial_max_slice_len(len)
                    .create()
                    .or_runtime_with(|| format!("cannot create {what}"))?;
                Publishing {
                    publisher,
                    _service: service,
                }
            }
        };
        Ok(&self.made.insert(made).publisher)
    }

    fn update_connections(&self) {
        if let Some(made) = &self.made {
            let _ = made.publisher.update_connections();
        }
    }
}

/// The world's side of a dopri5 agent's trial checkpoints: it follows them (its buffer holds
/// the latest [`transport::TRIAL_HISTORY`]) and republishes them for a successor.
struct TrialLink {
    sub: transport::TrialSubscriber,
    recent: VecDeque<(TrialHeader, Vec<Individual>)>,
    recovery: OnFirstHandOver<Individual, TrialHeader>,
    qos: StateQos,
    n: usize,
    _service: transport::TrialService,
}

impl TrialLink {
    fn new(node: &Participant, k: usize, qos: StateQos, n: usize) -> Result<Self, Failure> {
        let svc = node.trial_service(k, qos)?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(transport::TRIAL_HISTORY)
            .create()
            .or_runtime_with(|| format!("cannot follow the trials of swarm {k}"))?;
        Ok(TrialLink {
            sub,
            recent: Default::default(),
            recovery: OnFirstHandOver::new(),
            qos,
            n,
            _service: svc,
        })
    }

    fn stash(&mut self) {
        transport::drain_into(&self.sub, &mut self.recent, transport::TRIAL_HISTORY);
    }

    fn hand_over(&mut self, node: &Participant, k: usize) -> Result<(), Failure> {
        self.stash();
        let publisher = self.recovery.publisher(
            || node.trial_recovery_service(k, self.qos),
            self.n,
            &format!("trial recovery for swarm {k}"),
        )?;
        for (header, payload) in &self.recent {
            transport::send_copy(
                publisher,
                header,
                payload,
                &format!("the trials of swarm {k}"),
            )?;
        }
        Ok(())
    }
}

/// The world's side of an agent's records (`lbcs/swarm/<k>/inputs`): it follows them and
/// republishes the latest for a successor, which publishes them again: a monitor restarted
/// after both were lost still finds the records of the steps it has to log again.
struct RecordLink {
    sub: transport::InputsSubscriber,
    recent: VecDeque<(InputsHeader, Vec<PeerInput>)>,
    qos: StateQos,
    peers: usize,
    recovery: OnFirstHandOver<PeerInput, InputsHeader>,
    _service: transport::InputsService,
}

impl RecordLink {
    fn new(node: &Participant, k: usize, qos: StateQos, peers: usize) -> Result<Self, Failure> {
        let svc = node.inputs_service(k, qos)?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(qos.history())
            .create()
            .or_runtime_with(|| format!("cannot follow the inputs of swarm {k}"))?;
        Ok(RecordLink {
            sub,
            recent: Default::default(),
            qos,
            peers,
            recovery: OnFirstHandOver::new(),
            _service: svc,
        })
    }

    fn stash(&mut self) {
        transport::drain_records(&self.sub, &mut self.recent, self.qos.history());
    }

    fn hand_over(&mut self, node: &Participant, k: usize) -> Result<(), Failure> {
        self.stash();
        let publisher = self.recovery.publisher(
            || node.inputs_recovery_service(k, self.qos),
            self.peers.max(1),
            &format!("inputs recovery for swarm {k}"),
        )?;
        for (header, payload) in &self.recent {
            let what = format!(
                "the record of step {} of swarm {}",
                header.step, header.swarm
            );
            transport::send_copy(publisher, header, payload, &what)?;
        }
        Ok(())
    }
}

/// Every swarm's state services as the world follows them.
struct SwarmPorts {
    states: Vec<transport::StateService>,
    state_subs: Vec<transport::StateSubscriber>,
}

impl SwarmPorts {
    fn create(node: &Participant, r: &Resolved, qos: StateQos) -> Result<Self, Failure> {
        let mut ports = SwarmPorts {
            states: Vec::new(),
            state_subs: Vec::new(),
        };
        for k in 0..r.model.swarm_count() {
            let s = node.state_service(k, qos)?;
            ports.state_subs.push(
                s.subscriber_builder()
                    .buffer_size(qos.history())
                    .create()
                    .or_runtime_with(|| format!("cannot follow swarm {k}"))?,
            );
            ports.states.push(s);
        }
        Ok(ports)
    }
}

/// The world's inbox, and a notifier for every agent (in swarm order) and the monitor (last).
struct WakeUps {
    inbox: transport::Inbox,
    wake: Vec<transport::Notifier>,
    services: Vec<transport::EventService>,
}

impl WakeUps {
    fn create(node: &Participant, swarms: usize) -> Result<Self, Failure> {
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
        Ok(WakeUps {
            inbox,
            wake,
            services,
        })
    }
}

/// A run id names one run: refuses it while a world of that id lives.
fn refuse_run_in_progress(domain: &transport::Domain) -> Result<(), Failure> {
    let run_id = domain.run_id();
    domain.cleanup_dead_nodes();
    if domain.node_alive(transport::WORLD_NODE) {
        return Err(Failure::bad_input(format!(
            "error: flag `--run-id`: run `{run_id}` is already in progress\n  fix: choose another run id, or leave it out to get a fresh one"
        )));
    }
    Ok(())
}

/// The clock of a run that is joining.
fn joining_clock(r: &Resolved) -> Clock {
    let method = r.scenario.time.integrator;
    // An adaptive run's length is known only when its last step is accepted; the monitor
    // says so then.
    let final_round = match method {
        Integrator::Dopri5 => u64::MAX,
        _ => r.fixed_steps() * integrate::rounds_per_step(method),
    };
    Clock {
        layout_hash: LAYOUT_HASH,
        seq: 0,
        horizon: 0,
        final_round,
        started_unix_ns: SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
        go_unix_ns: 0,
        phase: Phase::Joining as u32,
        stop_reason: 0,
        world_pid: std::process::id(),
        restarts: 0,
        faults: 0,
        window: r.scenario.lockstep.window as u32,
    }
}

fn publish_scenario(publisher: &Publisher<[u8]>, text: &str) -> Result<(), Failure> {
    publisher
        .loan_slice_uninit(text.len())
        .or_runtime("cannot loan the scenario sample")?
        .write_from_slice(text.as_bytes())
        .send()
        .or_runtime("cannot publish the scenario")?;
    Ok(())
}

impl WorldPorts {
    /// Creates the world's node and ports in `domain`, publishes the scenario and the
    /// joining clock; returns them with the world's inbox.
    pub fn create(
        r: &Resolved,
        domain: &transport::Domain,
    ) -> Result<(WorldPorts, transport::Inbox), Failure> {
        refuse_run_in_progress(domain)?;
        let node = Participant::new(domain, transport::WORLD_NODE)?;
        let swarms = r.model.swarm_count();
        let qos = StateQos::of(r);
        let text = r.to_toml();
        let scenario_service = node.create_scenario_service()?;
        let scenario_pub = scenario_service
            .publisher_builder()
            .initial_max_slice_len(text.len())
            .create()
            .or_runtime("cannot publish the scenario")?;
        publish_scenario(&scenario_pub, &text)?;
        let clock_service = node.clock_service()?;
        let clock_pub = clock_service
            .publisher_builder()
            .create()
            .or_runtime("cannot publish the clock")?;
        let progress_service = node.progress_service()?;
        let progress_sub = progress_service
            .subscriber_builder()
            .create()
            .or_runtime("cannot follow the monitor")?;
        let swarm_ports = SwarmPorts::create(&node, r, qos)?;
        let wake_ups = WakeUps::create(&node, swarms)?;
        let trials = match r.scenario.time.integrator {
            Integrator::Dopri5 => (0..swarms)
                .map(|k| TrialLink::new(&node, k, qos, r.start[k].len()))
                .collect::<Result<_, _>>()?,
            _ => Vec::new(),
        };
        let records = (0..swarms)
            .map(|k| RecordLink::new(&node, k, qos, swarms - 1))
            .collect::<Result<_, _>>()?;
        // The world and the monitor, and every peer unless the peers read the run's board.
        let subscribers_when_connected = match domain.has_state_board(r) {
            true => 2,
            false => swarms + 1,
        };
        let mut ports = WorldPorts {
            subscribers_when_connected,
            node,
            clock_pub,
            scenario_pub,
            progress_sub,
            state_subs: swarm_ports.state_subs,
            states: swarm_ports.states,
            recent: vec![Default::default(); swarms],
            recovery: (0..swarms).map(|_| OnFirstHandOver::new()).collect(),
            qos,
            counts: r.start.iter().map(|p| p.len()).collect(),
            trials,
            records,
            progress_service,
            wake: wake_ups.wake,
            _services: wake_ups.services,
            _clock_service: clock_service,
            _scenario_service: scenario_service,
            clock: joining_clock(r),
            scenario_text: text,
            clock_sent: Instant::now(),
        };
        ports.publish_clock()?;
        Ok((ports, wake_ups.inbox))
    }

    pub fn publish_clock(&mut self) -> Result<(), Failure> {
        self.send_clock()?;
        self.notify_everyone();
        Ok(())
    }

    /// Wakes every agent and the monitor.
    pub fn notify_everyone(&self) {
        transport::Notifier::notify_all(&self.wake);
    }

    /// Sends the clock without waking anyone: the heartbeat of a run spread over hosts.
    pub fn send_clock(&mut self) -> Result<(), Failure> {
        self.clock.seq += 1;
        self.clock_sent = Instant::now();
        self.clock_pub
            .send_copy(self.clock)
            .or_runtime("cannot publish the clock")?;
        Ok(())
    }

    pub fn publish_scenario(&self) -> Result<(), Failure> {
        publish_scenario(&self.scenario_pub, &self.scenario_text)
    }

    /// Publishes a moved horizon and wakes the agents, which may sleep on the old one; the
    /// monitor never waits for the horizon, so it is left alone (waking it would put the world
    /// on its path for nothing).
    pub fn publish_horizon(&mut self, swarms: usize) -> Result<(), Failure> {
        self.send_clock()?;
        transport::Notifier::notify_all(&self.wake[..swarms]);
        Ok(())
    }

    pub fn latest_progress(&self, into: &mut Option<Progress>) -> Result<(), Failure> {
        while let Some(p) = self
            .progress_sub
            .receive()
            .or_runtime("cannot read the monitor's progress")?
        {
            *into = Some(*p.payload());
        }
        Ok(())
    }

    /// Lets the publishers serve who joined (a watcher joining mid-run gets the scenario and
    /// the clock history from this) while the world joins the run.
    pub fn update_joining_connections(&self) {
        let _ = self.scenario_pub.update_connections();
        let _ = self.clock_pub.update_connections();
    }

    /// [`WorldPorts::update_joining_connections`], and the ports a hand-over needs.
    pub fn update_connections(&self) {
        self.update_joining_connections();
        // Records before states: a successor that has its states has their records.
        for r in &self.records {
            let _ = r.sub.update_connections();
            r.recovery.update_connections();
        }
        for p in &self.recovery {
            p.update_connections();
        }
        // Connect to every (new) agent's data segment while it lives: its queued samples then
        // stay readable after it exits, also when it exits cleanly and removes the segment.
        for sub in &self.state_subs {
            let _ = sub.update_connections();
        }
        for t in &self.trials {
            let _ = t.sub.update_connections();
            t.recovery.update_connections();
        }
    }

    /// Moves what the world's subscription to swarm k holds (its latest `qos.history()` samples,
    /// queued in shared memory) into `recent`. Samples of a dead agent stay readable here:
    /// the world mapped them while the agent lived.
    pub fn stash_recent(&mut self, k: usize) {
        if let Some(trials) = self.trials.get_mut(k) {
            trials.stash();
        }
        self.records[k].stash();
        transport::drain_into(&self.state_subs[k], &mut self.recent[k], self.qos.history());
    }

    /// Latest round each agent has published.
    pub fn agent_rounds(&mut self) -> Vec<Option<u64>> {
        (0..self.recent.len())
            .map(|k| {
                self.stash_recent(k);
                self.recent[k].back().map(|(h, _)| h.round)
            })
            .collect()
    }

    /// Publishes swarm k's latest samples on `lbcs/swarm/<k>/recovery`, whose history a
    /// restarted agent reads to rebuild its step exactly.
    pub fn hand_over(&mut self, k: usize) -> Result<(), Failure> {
        self.stash_recent(k);
        let node = &self.node;
        if let Some(trials) = self.trials.get_mut(k) {
            trials.hand_over(node, k)?;
        }
        self.records[k].hand_over(node, k)?;
        let qos = self.qos;
        let publisher = self.recovery[k].publisher(
            || node.recovery_service(k, qos),
            self.counts[k],
            &format!("recovery for swarm {k}"),
        )?;
        for (header, payload) in &self.recent[k] {
            transport::send_copy(
                publisher,
                header,
                payload,
                &format!("the hand-over of swarm {k}"),
            )?;
        }
        Ok(())
    }

    /// The processes that have not connected yet: agents by swarm index, then the monitor
    /// (None). Every agent and the monitor create their subscriptions before their
    /// publisher, so a publisher on every state service and on the progress service means no
    /// start sample can be missed. The subscriber count alone would not do: watchers
    /// subscribe too.
    pub fn not_connected(&self) -> Vec<Option<usize>> {
        let mut missing: Vec<Option<usize>> = (self.states.iter().enumerate())
            .filter(|(_, s)| {
                let d = s.dynamic_config();
                d.number_of_publishers() != 1
                    || d.number_of_subscribers() < self.subscribers_when_connected
            })
            .map(|(k, _)| Some(k))
            .collect();
        let monitor = self
            .progress_service
            .dynamic_config()
            .number_of_publishers()
            == 1;
        if !monitor {
            missing.push(None);
        }
        missing
    }
}
