//! What the monitor opens in the run's domain: a subscription to every swarm's states, the
//! progress it publishes to the world, its own inbox, and (resuming across hosts) a notifier
//! for every agent to ask for its latest state again.

use iceoryx2::port::publisher::Publisher;
use lbcs::error::{Context, Failure};
use lbcs::protocol::{Progress, StateHeader};
use lbcs::scenario::Resolved;
use lbcs::transport::{
    self, Bell, EventService, Inbox, Notifier, Participant, ProgressService, StateQos,
    StateService, StateSubscriber, Svc,
};

/// The monitor's ports. The services are kept only so that they live as long as their ports.
pub struct Ports {
    /// Swarm k's states, with the history a resuming monitor reads back.
    pub swarms: Vec<StateSubscriber>,
    /// What each swarm's agent computed its steps with.
    pub inputs: Vec<transport::InputsSubscriber>,
    progress: Publisher<Svc, Progress, ()>,
    /// Where the world and the agents wake the monitor.
    pub inbox: Inbox,
    /// Agent k's inbox, to ask it to send its latest state again; empty unless resuming a run
    /// spread over hosts.
    agents: Vec<Notifier>,
    _swarm_services: Vec<StateService>,
    _inputs_services: Vec<transport::InputsService>,
    _progress_service: ProgressService,
    _agent_events: Vec<EventService>,
    _own_events: EventService,
}

impl Ports {
    /// Opens the ports of a monitor of the run `r`; `resume` when it rejoins a run in progress.
    pub fn open(me: &Participant, r: &Resolved, resume: bool) -> Result<Ports, Failure> {
        let swarms = r.model.swarm_count();
        let qos = StateQos::of(r);
        let mut swarm_services = Vec::new();
        let mut subscribers = Vec::new();
        for k in 0..swarms {
            let svc = me.state_service(k, qos)?;
            subscribers.push(
                svc.subscriber_builder()
                    // A resuming monitor reads up to a window and a step back from history.
                    .buffer_size(qos.history())
                    .create()
                    .or_runtime_with(|| format!("cannot subscribe to swarm {k}"))?,
            );
            swarm_services.push(svc);
        }
        let mut inputs_services = Vec::new();
        let mut inputs = Vec::new();
        for k in 0..swarms {
            let svc = me.inputs_service(k, qos)?;
            inputs.push(
                svc.subscriber_builder()
                    .buffer_size(qos.history())
                    .create()
                    .or_runtime_with(|| format!("cannot subscribe to the inputs of swarm {k}"))?,
            );
            inputs_services.push(svc);
        }
        let progress_service = me.progress_service()?;
        let progress = progress_service
            .publisher_builder()
            .create()
            .or_runtime("cannot publish progress (is another monitor attached?)")?;
        // Across hosts a resumed monitor gets a remote agent's history only once that agent's
        // link sends again: it asks the agents to send their latest state again (see
        // `Ports::missing`).
        let mut agents = Vec::new();
        let mut agent_events = Vec::new();
        if resume && me.is_spread_over_hosts() {
            for k in 0..swarms {
                let events = me.event_service(&transport::names::agent_events(k))?;
                agents.push(me.notifier(&events, Bell::Agent(k))?);
                agent_events.push(events);
            }
        }
        let own_events = me.event_service(transport::names::MONITOR_EVENTS)?;
        let inbox = me.inbox(&own_events, Bell::Monitor)?;
        Ok(Ports {
            swarms: subscribers,
            inputs,
            progress,
            inbox,
            agents,
            _swarm_services: swarm_services,
            _inputs_services: inputs_services,
            _progress_service: progress_service,
            _agent_events: agent_events,
            _own_events: own_events,
        })
    }

    /// Publishes the monitor's progress (the world reads the latest one; a lost sample is
    /// replaced by the next).
    pub fn publish(&self, progress: Progress) {
        let _ = self.progress.send_copy(progress);
    }

    /// The notifiers of the agents whose state of the awaited label (`have[k]`) is missing.
    pub fn missing<'a>(
        &'a self,
        have: &'a [Option<StateHeader>],
    ) -> impl Iterator<Item = &'a Notifier> + 'a {
        self.agents
            .iter()
            .zip(have)
            .filter(|(_, got)| got.is_none())
            .map(|(notifier, _)| notifier)
    }
}
