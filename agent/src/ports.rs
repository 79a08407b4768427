//! Everything an agent opens in the run's domain, in one [`Ports`]: the peers' states (their
//! subscriptions, or the run's state board) and doorbells, its own state (and dopri5 trial)
//! publisher, the monitor's doorbell, its own inbox and, for a successor, the world's
//! hand-over; and publishing and reading through them.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use lbcs::board::{Posted, StateBoard};
use lbcs::doorbell::Arrivals;
use lbcs::error::{Context, Failure};
use lbcs::integrate::Integrator;
use lbcs::model::{Model, SwarmEval, SwarmPositions};
use lbcs::protocol::{
    Individual, InputsHeader, LAYOUT_HASH, PeerInput, StateHeader, TrialHeader, positions_digest,
};
use lbcs::scenario::Resolved;
use lbcs::transport::{self, Participant, StateQos};

use crate::faults::Tamper;
use crate::integration::Label;

type StatePublisher =
    iceoryx2::port::publisher::Publisher<transport::Svc, [Individual], StateHeader>;

/// A state just published (see [`Ports::publish_state`]).
pub struct Published {
    /// What was sent, to send the same state again on request.
    pub header: StateHeader,
    /// Whether the peers have what they wait for now: this state was the last of its round
    /// to come, or the run has no round barrier (every state wakes the peers then).
    pub completes_round: bool,
}

/// A peer swarm: its states and the doorbell that tells its agent a state of ours is out.
pub struct Peer {
    pub index: usize,
    /// None where the run has a state board: the peer's states are read there.
    subscription: Option<Subscription>,
    pub notifier: transport::Notifier,
    _events: Option<transport::EventService>,
}

/// A subscription to a peer's states and the service it is on (dropped after it).
struct Subscription {
    sub: transport::StateSubscriber,
    _svc: transport::StateService,
}

impl Peer {
    /// The subscription to the peer's states; a run with a state board has none (a `latest`
    /// run never has a board, see [`lbcs::board::counts_on_board`]).
    pub fn subscriber(&self) -> Result<&transport::StateSubscriber, Failure> {
        self.subscription.as_ref().map(|s| &s.sub).ok_or_else(|| {
            Failure::runtime(format!(
                "swarm {}'s states are on the run's state board, not subscribed to",
                self.index
            ))
        })
    }
}

/// What the world hands over to a successor: the predecessor's latest states, its records of
/// what its steps used and, for dopri5, its trial checkpoints.
pub struct Recovery {
    pub states: transport::StateSubscriber,
    pub records: transport::InputsSubscriber,
    pub trials: Option<transport::TrialSubscriber>,
    _states_svc: transport::StateService,
    _records_svc: transport::InputsService,
    _trials_svc: Option<transport::TrialService>,
}

/// This agent's ports in the run's domain, and who it is: swarm `k` (`name`) of `n`
/// individuals.
pub struct Ports {
    pub k: usize,
    pub name: String,
    pub n: usize,
    /// The run is spread over hosts (see `lbcs-world link`).
    pub spread: bool,
    pid: u32,
    pub peers: Vec<Peer>,
    trial_publisher: Option<transport::TrialPublisher>,
    inputs_publisher: transport::InputsPublisher,
    publisher: StatePublisher,
    monitor: transport::Notifier,
    pub inbox: transport::Inbox,
    /// The run's round barrier, where it has doorbells: then only the state that completes a
    /// round wakes the peers (see [`Ports::publish_state`]).
    barrier: Option<Arrivals<'static>>,
    /// The run's state board, where it has one: every state goes on it too, and the peers'
    /// are read from it (see [`lbcs::board`]).
    board: Option<StateBoard>,
    swarms: usize,
    /// Some for a successor of a lost agent.
    pub recovery: Option<Recovery>,
    _trial_service: Option<transport::TrialService>,
    _inputs_service: transport::InputsService,
    _own_service: transport::StateService,
    _monitor_events: transport::EventService,
    _own_events: transport::EventService,
}

impl Ports {
    /// Opens the ports of swarm `k` in run `run_id`; `resume` also opens the hand-over.
    pub fn open(
        me: &Participant,
        r: &Resolved,
        k: usize,
        resume: bool,
        run_id: &str,
    ) -> Result<Ports, Failure> {
        let qos = StateQos::of(r);
        let name = r.scenario.swarm[k].name.clone();
        let n = r.start[k].len();
        let board = me.domain().state_board(r)?;
        let peers = open_peers(me, r.model.swarm_count(), k, qos, board.is_none())?;
        // Subscribed to every peer (where the run has no board) before publishing: the world
        // starts the run once every state service has its publisher, and an agent's publisher
        // must imply its subscriptions (a watcher's subscription may make the subscriber
        // counts look complete early).
        // dopri5: the trial checkpoints a successor of this agent would need.
        let trial_service = match r.scenario.time.integrator {
            Integrator::Dopri5 => Some(me.trial_service(k, qos)?),
            _ => None,
        };
        let trial_publisher = match &trial_service {
            Some(svc) => Some(
                svc.publisher_builder()
                    .initial_max_slice_len(n)
                    .allocation_strategy(AllocationStrategy::Static)
                    .create()
                    .or_runtime_with(|| format!("cannot publish the trials of swarm {k}"))?,
            ),
            None => None,
        };
        let own_service = me.state_service(k, qos)?;
        let publisher = own_service
            .publisher_builder()
            .initial_max_slice_len(n)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| {
                Failure::bad_input(format!(
                    "error: flag `--swarm`: swarm `{name}` of run `{run_id}` already has an agent ({e:?})\n  fix: each swarm takes exactly one agent; stop the other one first"
                ))
            })?;
        // After the state's publisher, which refuses a second agent of the swarm by name.
        let inputs_service = me.inputs_service(k, qos)?;
        let inputs_publisher = inputs_service
            .publisher_builder()
            .initial_max_slice_len(peers.len().max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .or_runtime_with(|| format!("cannot publish the inputs of swarm {k}"))?;
        let monitor_events = me.event_service(transport::names::MONITOR_EVENTS)?;
        let monitor = me.notifier(&monitor_events, transport::Bell::Monitor)?;
        let own_events = me.event_service(&transport::names::agent_events(k))?;
        let inbox = me.inbox(&own_events, transport::Bell::Agent(k))?;
        let recovery = match resume {
            true => Some(open_recovery(me, k, qos, trial_service.is_some())?),
            false => None,
        };
        Ok(Ports {
            k,
            name,
            n,
            spread: me.is_spread_over_hosts(),
            pid: std::process::id(),
            peers,
            trial_publisher,
            inputs_publisher,
            publisher,
            monitor,
            inbox,
            barrier: me.domain().round_barrier(),
            board,
            swarms: r.model.swarm_count(),
            recovery,
            _trial_service: trial_service,
            _inputs_service: inputs_service,
            _own_service: own_service,
            _monitor_events: monitor_events,
            _own_events: own_events,
        })
    }

    /// Publishes this swarm's state `out` labelled `round` and `label`; returns the header it
    /// sent, to send the same state again on request, and whether the state completes its
    /// round.
    pub fn publish_state(
        &self,
        model: &Model,
        round: u64,
        label: &Label,
        out: Outgoing,
    ) -> Result<Published, Failure> {
        let Outgoing {
            pos,
            vel,
            eval,
            tamper,
            deadline_misses,
        } = out;
        let centre = model.centre(self.k, pos);
        let mut header = StateHeader {
            layout_hash: LAYOUT_HASH,
            round,
            step: label.step,
            digest: positions_digest(pos),
            published_unix_ns: lbcs::impairment::unix_now_ns(),
            deadline_misses,
            swarm: self.k as u32,
            stage: label.stage,
            count: self.n as u32,
            pid: self.pid,
            t: label.t,
            dt: label.dt,
            cx: centre.centroid.x,
            cy: centre.centroid.y,
            prev_t: label.prev_t,
            prev_s: label.prev_s,
            error: label.error,
            ..StateHeader::default()
        };
        header.carry_sets(eval);
        if tamper.lie {
            header.prev_t = falsified(header.prev_t);
            header.prev_min_q = falsified(header.prev_min_q);
        }
        self.send(&header, pos, vel, tamper.flip_x)?;
        let completes_round = match &self.barrier {
            Some(barrier) => barrier.arrive(round, self.swarms),
            None => true,
        };
        Ok(Published {
            header,
            completes_round,
        })
    }

    /// Reads peer `p`'s state labelled `round`, its positions into `into`, from the board or
    /// its subscription; None while it has not arrived.
    pub fn receive_peer(
        &self,
        p: &Peer,
        round: u64,
        into: &mut SwarmPositions,
    ) -> Result<Option<Posted>, Failure> {
        if let Some(board) = &self.board {
            return board.read(p.index, round, into);
        }
        let header = transport::receive_label(p.subscriber()?, p.index, round, Some(into))?;
        Ok(header.map(|h| posted(&h)))
    }

    /// Publishes a predecessor's record again (the hand-over).
    pub fn publish_record_copy(
        &self,
        header: &InputsHeader,
        payload: &[PeerInput],
    ) -> Result<(), Failure> {
        let what = format!("the record of step {} again", header.step);
        transport::send_copy(&self.inputs_publisher, header, payload, &what)
    }

    /// Publishes what step `step` was computed with (before the state it produced, so that
    /// whoever has the state has its inputs).
    pub fn publish_inputs(
        &self,
        (step, t): (u64, f64),
        inputs: &[PeerInput],
    ) -> Result<(), Failure> {
        let header = InputsHeader {
            layout_hash: LAYOUT_HASH,
            step,
            t,
            swarm: self.k as u32,
            count: inputs.len() as u32,
        };
        transport::send_copy(&self.inputs_publisher, &header, inputs, "a step's record")
    }

    /// Publishes a state under `header` again (on request).
    pub fn publish_again(
        &self,
        header: &StateHeader,
        pos: &SwarmPositions,
        vel: &SwarmPositions,
    ) -> Result<(), Failure> {
        self.send(header, pos, vel, None)?;
        self.arrive_again(header.round);
        Ok(())
    }

    /// Sends one state; `flip_x`: the individual whose x reaches the sample with its lowest
    /// bit flipped (a `corrupt` fault).
    fn send(
        &self,
        header: &StateHeader,
        pos: &SwarmPositions,
        vel: &SwarmPositions,
        flip_x: Option<usize>,
    ) -> Result<(), Failure> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(self.n)
            .or_runtime("cannot loan a state sample")?;
        *sample.user_header_mut() = *header;
        let mut sample = transport::write_state(sample, pos, vel)?;
        if let Some(o) = flip_x.and_then(|i| sample.payload_mut().get_mut(i)) {
            o.x = corrupted(o.x);
        }
        sample
            .send()
            .or_runtime_with(|| format!("cannot publish state {}", header.round))?;
        if let Some(board) = &self.board {
            // What the sample says, the flipped bit of a `corrupt` fault too.
            let x = |i: usize| match flip_x == Some(i) {
                true => corrupted(pos.xs[i]),
                false => pos.xs[i],
            };
            board.post(self.k, posted(header), |i| (x(i), pos.ys[i]));
        }
        Ok(())
    }

    /// Publishes a copy of a state taken from shared memory (the hand-over).
    pub fn publish_copy(
        &self,
        header: &StateHeader,
        payload: &[Individual],
    ) -> Result<(), Failure> {
        let what = format!("state {} again", header.round);
        transport::send_copy(&self.publisher, header, payload, &what)?;
        if let Some(board) = &self.board {
            board.post(self.k, posted(header), |i| (payload[i].x, payload[i].y));
        }
        self.arrive_again(header.round);
        Ok(())
    }

    /// Counts a state sent again in at the barrier; its senders ring every peer themselves.
    fn arrive_again(&self, round: u64) {
        if let Some(barrier) = &self.barrier {
            barrier.arrive_again(round, self.swarms);
        }
    }

    /// dopri5: publishes the checkpoint of the trial the decision round `round` began
    /// (header, start positions, k1); nothing for the fixed-step methods.
    pub fn publish_trial(
        &self,
        round: u64,
        checkpoint: Option<(TrialHeader, &SwarmPositions, &SwarmPositions)>,
    ) -> Result<(), Failure> {
        let (Some(publisher), Some((header, x0, k1))) = (&self.trial_publisher, checkpoint) else {
            return Ok(());
        };
        let mut sample = publisher
            .loan_slice_uninit(self.n)
            .or_runtime("cannot loan a trial sample")?;
        *sample.user_header_mut() = header;
        sample
            .write_from_fn(|i| Individual {
                x: x0.xs[i],
                y: x0.ys[i],
                vx: k1.xs[i],
                vy: k1.ys[i],
            })
            .send()
            .or_runtime_with(|| format!("cannot publish trial {round}"))?;
        Ok(())
    }

    /// Rings every peer's doorbell: a state of ours is out.
    pub fn wake_peers(&self) {
        transport::Notifier::notify_all(self.peers.iter().map(|p| &p.notifier));
    }

    /// Rings the monitor's doorbell.
    pub fn wake_monitor(&self) {
        self.monitor.notify();
    }

    /// A restarted peer or monitor gets this agent's history once it connects.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
        let _ = self.inputs_publisher.update_connections();
    }
}

/// What a peer reads of a state's header.
fn posted(h: &StateHeader) -> Posted {
    Posted {
        round: h.round,
        error: h.error,
        published_unix_ns: h.published_unix_ns,
    }
}

/// The peers' doorbells and, unless the run has a state board (`subscribe` false), their
/// state subscriptions: with a board an agent opens no peer's service, and a start-up of K
/// agents opens O(K) services instead of K².
fn open_peers(
    me: &Participant,
    swarms: usize,
    k: usize,
    qos: StateQos,
    subscribe: bool,
) -> Result<Vec<Peer>, Failure> {
    let mut peers = Vec::new();
    for l in (0..swarms).filter(|&l| l != k) {
        let subscription = match subscribe {
            true => {
                let (svc, sub) = me.subscribe_to_peer(l, qos)?;
                Some(Subscription { sub, _svc: svc })
            }
            false => None,
        };
        let (notifier, events) = me.peer_notifier(
            &transport::names::agent_events(l),
            transport::Bell::Agent(l),
        )?;
        peers.push(Peer {
            index: l,
            subscription,
            notifier,
            _events: events,
        });
    }
    Ok(peers)
}

fn open_recovery(
    me: &Participant,
    k: usize,
    qos: StateQos,
    with_trials: bool,
) -> Result<Recovery, Failure> {
    let states_svc = me.recovery_service(k, qos)?;
    let states = states_svc
        .subscriber_builder()
        .buffer_size(qos.history())
        .create()
        .or_runtime_with(|| format!("cannot read the recovery of swarm {k}"))?;
    let (trials_svc, trials) = match with_trials {
        true => {
            let svc = me.trial_recovery_service(k, qos)?;
            let sub = svc
                .subscriber_builder()
                .buffer_size(transport::TRIAL_HISTORY)
                .create()
                .or_runtime_with(|| format!("cannot read the trial recovery of swarm {k}"))?;
            (Some(svc), Some(sub))
        }
        false => (None, None),
    };
    let records_svc = me.inputs_recovery_service(k, qos)?;
    let records = records_svc
        .subscriber_builder()
        .buffer_size(qos.history())
        .create()
        .or_runtime_with(|| format!("cannot read the inputs recovery of swarm {k}"))?;
    Ok(Recovery {
        states,
        records,
        trials,
        _states_svc: states_svc,
        _records_svc: records_svc,
        _trials_svc: trials_svc,
    })
}

/// A state to publish: the positions, the velocities and the evaluation of the round that
/// computed them, and what a fault of the plan does to their publication.
pub struct Outgoing<'s> {
    pub pos: &'s SwarmPositions,
    pub vel: &'s SwarmPositions,
    pub eval: Option<&'s SwarmEval>,
    pub tamper: Tamper,
    /// Steps this swarm finished late so far (`time.rate`).
    pub deadline_misses: u64,
}

/// A coordinate with its lowest bit flipped (a `corrupt` fault).
fn corrupted(x: f64) -> f64 {
    f64::from_bits(x.to_bits() ^ 1)
}

/// A value that is certainly not `v` (a `lie` fault's claim): finite, and never equal.
fn falsified(v: f64) -> f64 {
    if v.is_finite() {
        v + v.abs().max(1.0)
    } else {
        0.0
    }
}
