//! The round loop: each round an agent awaits its inputs (the world's horizon and every
//! peer's state labelled r), evaluates its swarm's controllers, advances its integration and
//! publishes its state labelled r + 1.
//!
//! With `time.coupling = "latest"` only a step's first round waits, and not for its peers'
//! states of that round: for the horizon and — once, before its first step — a state of every
//! peer. The step then holds the newest state of each peer
//! its links delivered (see [`crate::peer_states`]) over all its stages, and publishes only the
//! state that ends it.
//!
//! # The hot path
//!
//! A run is made of rounds, and both the lockstep bit-identity with `reference` and the
//! bench's numbers hang on what one costs. Inside a round — from
//! [`Rounds::evaluate_own_part`] to [`Rounds::publish`] — an agent must never:
//! - allocate: every buffer (the swarms' positions, the next state, the gradient, the
//!   velocity, the centres, the peers' flags and errors, the round times) is made before the
//!   first round and reused; publishing writes straight into a loaned shared-memory sample
//!   (a `latest` agent's copies of states on their links are reused too, and only grow
//!   while more are in flight than ever before);
//! - make a syscall beyond the wake-up: the wait in its inbox (or, where its process serves
//!   several swarms, the process's one sleep for all of them, see [`crate::host`]) and the
//!   doorbells it rings
//!   (reading the wall clock, which states carry and links delay, is a vDSO call; a traced
//!   agent hands its rounds' stamps to its trace writer every 4,096 rounds, a lock and a
//!   wake-up, see [`crate::trace_writer`]);
//!   no file I/O, no sleeping (a `delay` fault of the plan is the exception: it is the test);
//! - log: not one `tracing` call per round (again only a fault of the plan warns);
//! - reorder its steps: the evaluation's sums, the stepper's stages and the published labels
//!   follow the reference's order exactly, and the bench compares the wait with the rest.
//!
//! An error (a failed publish, a lost world) ends the process, so only it formats messages.

use iceoryx2::waitset::WaitSetGuard;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::impairment::{Links, Pace, unix_now_ns};
use lbcs::join::{ResendRequests, WorldLink};
use lbcs::model::{Model, OwnPart, SwarmCentre, SwarmEval, SwarmPositions};
use lbcs::protocol::{Clock, Phase, StateHeader};
use lbcs::scenario::Coupling;
use lbcs::transport::Svc;
use std::path::Path;

use crate::faults::{Fate, Faults};
use crate::host::Host;
use crate::integration::{Integration, Label};
use crate::peer_states::PeerStates;
use crate::ports::{Outgoing, Ports};
use crate::round_times::RoundTimes;

/// Where an agent stands before its first round: from its start state, or from the world's
/// hand-over of a lost predecessor.
pub struct Standing {
    pub integration: Integration,
    /// Every swarm's positions; this swarm's as last published.
    pub positions: Vec<SwarmPositions>,
    /// The velocity published with this swarm's state.
    pub vel: SwarmPositions,
    /// The round to compute next.
    pub round: u64,
    /// The latest state this agent published, to send again on request.
    pub last_sent: Option<StateHeader>,
    /// This agent has published its last state (see [`Rounds`]).
    pub done: bool,
}

/// What the rounds go by, fixed before the first.
pub struct Plan<'a> {
    pub model: &'a Model,
    /// The world's clock at the go: the final round and the window.
    pub go: Clock,
    /// This agent's faults of the run's plan still to come.
    pub faults: Faults,
    /// Skip the model evaluation (benchmarks only).
    pub null_controller: bool,
    /// Where to write every round's time (`--round-times`).
    pub round_times: Option<&'a Path>,
    /// Where to write this agent's track of the run's timeline (`--trace`).
    pub trace: Option<&'a Path>,
    pub coupling: Coupling,
    /// What the links from the peers do to their states.
    pub links: Links,
    /// `time.rate` from the world's go.
    pub pace: Pace,
    /// The CPUs this agent had before it pinned itself (for its trace writer).
    pub cpus: Option<lbcs::affinity::SavedMask>,
}

/// A peer's state of the round, read from shared memory.
#[derive(Clone, Copy)]
struct Arrived {
    /// Its dopri5 error contribution.
    error: f64,
    published_ns: u64,
    /// When its link delivers it (Unix ns); 0 on an ideal link.
    delivered_ns: u64,
}

/// The agent's rounds: its ports, the world, and the state one round hands to the next.
pub struct Rounds<'a> {
    model: &'a Model,
    ports: &'a Ports,
    world: &'a mut WorldLink,
    /// Keeps the inbox attached to its wait set.
    guard: WaitSetGuard<'a, 'a, Svc>,
    faults: Faults,
    null_controller: bool,
    round_times_file: Option<&'a Path>,
    k: usize,
    final_round: u64,
    notify_every: u64,
    integration: Integration,
    positions: Vec<SwarmPositions>,
    next: SwarmPositions,
    grad: SwarmPositions,
    vel: SwarmPositions,
    /// Set when this agent has published its last state (the run's end, or a step size
    /// underflow that the monitor sees too); it then only waits for the world's stop.
    done: bool,
    round: u64,
    /// The latest state this agent published (its positions and velocities are this swarm's
    /// in `positions` and `vel` until the next round is computed).
    last_sent: Option<StateHeader>,
    centres: Vec<SwarmCentre>,
    round_times: RoundTimes,
    /// Each peer's state labelled `round`, once it is in.
    have: Vec<Option<Arrived>>,
    coupling: Coupling,
    peer_states: PeerStates,
    pace: Pace,
    /// Steps this swarm finished after they were due (`time.rate`), the predecessors' too.
    deadline_misses: u64,
    /// The step (and its start time) whose inputs are recorded and go out with the state
    /// that ends it.
    recorded_step: Option<(u64, f64)>,
    errors: Vec<f64>,
    horizon_notified: u64,
    waiting_for_peers_since_resume: bool,
    resend_requests: ResendRequests,
    /// This swarm's own share of the round's evaluation (its intra-swarm pairs, see
    /// `Model::eval_own`), computed before waiting: the peers' states arrive meanwhile, and a
    /// round of lockstep then costs the slower agent's share of the pairs with the other
    /// swarms, not the slower agent's whole evaluation.
    own_part: Option<OwnPart>,
}

/// How the wait for a round's inputs ended.
enum Inputs {
    Ready,
    /// The world stopped the run.
    Stop,
}

impl<'a> Rounds<'a> {
    pub fn new(
        ports: &'a Ports,
        world: &'a mut WorldLink,
        guard: WaitSetGuard<'a, 'a, Svc>,
        plan: Plan<'a>,
        standing: Standing,
    ) -> Result<Self, Failure> {
        let final_round = plan.go.final_round;
        let window = u64::from(plan.go.window.max(1));
        let swarms = standing.positions.len();
        let deadline_misses = standing.last_sent.map_or(0, |h| h.deadline_misses);
        // Kept when asked for, or for the statistics an info-level log reports at the end.
        let record = plan.round_times.is_some()
            || plan.trace.is_some()
            || tracing::enabled!(tracing::Level::INFO);
        let mut round_times = RoundTimes::new(final_round, record);
        if let Some(dir) = plan.trace {
            // Agents after the world and the monitor in the timeline, in swarm order.
            let order = 2 + ports.k as u32;
            round_times = round_times.traced_into(dir, &ports.name, order, plan.cpus)?;
        }
        // Reused every round: no allocation on the per-round path.
        Ok(Rounds {
            model: plan.model,
            ports,
            world,
            guard,
            faults: plan.faults,
            null_controller: plan.null_controller,
            round_times_file: plan.round_times,
            k: ports.k,
            final_round,
            notify_every: (window / 2).max(1),
            integration: standing.integration,
            positions: standing.positions,
            next: SwarmPositions::zeros(ports.n),
            grad: SwarmPositions::zeros(ports.n),
            vel: standing.vel,
            done: standing.done,
            round: standing.round,
            last_sent: standing.last_sent,
            centres: Vec::with_capacity(swarms),
            round_times,
            have: vec![None; ports.peers.len()],
            coupling: plan.coupling,
            peer_states: PeerStates::new(plan.links, ports.k, &ports.peers),
            pace: plan.pace,
            deadline_misses,
            recorded_step: None,
            errors: vec![0.0; swarms],
            horizon_notified: u64::MAX,
            waiting_for_peers_since_resume: ports.recovery.is_some(),
            resend_requests: ResendRequests::default(),
            own_part: None,
        })
    }

    /// Round after round until the world's stop; where this process serves several swarms,
    /// every wait lets the others go on (see [`crate::host`]).
    pub async fn run(mut self, host: &Host) -> CommandResult {
        loop {
            self.round_times.begin(self.round);
            let step_start = self.integration.step_start(self.round);
            let inputs = match (self.coupling, step_start) {
                (Coupling::Lockstep, _) => {
                    self.evaluate_own_part();
                    self.await_inputs(step_start.is_some(), host).await?
                }
                (Coupling::Latest, Some(start)) => self.await_step(start, host).await?,
                (Coupling::Latest, None) => Inputs::Ready,
            };
            if let Inputs::Stop = inputs {
                return self.stop();
            }
            let eval = self.evaluate();
            let label = self.advance(eval.as_ref());
            self.ports
                .publish_trial(self.round, self.integration.trial_checkpoint(self.round))?;
            self.round += 1;
            self.round_times.computed();
            let Some(label) = label else {
                self.done = true;
                self.ports.wake_monitor();
                self.round_times.end(false);
                continue;
            };
            if self.coupling == Coupling::Latest && label.stage != 0 {
                // Within a step: its stage states are this agent's alone.
                std::mem::swap(&mut self.positions[self.k], &mut self.next);
                self.round_times.end(false);
                continue;
            }
            let published = self.publish(&label, eval.as_ref(), host).await?;
            self.round_times.end(published);
        }
    }

    /// This swarm's own share of the evaluation, before the peers' states are in.
    fn evaluate_own_part(&mut self) {
        let k = self.k;
        if !self.done
            && self.round < self.final_round
            && self.integration.evaluates(self.round)
            && !self.null_controller
        {
            let centre = self.model.centre(k, &self.positions[k]);
            self.own_part =
                Some(
                    self.model
                        .eval_own(k, &self.positions[k], centre, &mut self.grad),
                );
        }
    }

    /// Waits for permission (the horizon) and for every peer's state labelled `round`,
    /// delivered by its link; records them when the round begins a step (`step_start`), or
    /// when this agent has no record of its step yet (a successor that resumes mid-step).
    async fn await_inputs(&mut self, step_start: bool, host: &Host) -> Result<Inputs, Failure> {
        self.round_times.waiting();
        let sleeps = self.ports.inbox.sleeps();
        loop {
            let clock = self.world.poll()?;
            if Phase::from_u32(clock.phase) == Phase::Stop {
                return Ok(Inputs::Stop);
            }
            self.receive_peers()?;
            let allowed = self.allowed(&clock);
            let arrived = self.have.iter().all(Option::is_some);
            let ready_at = self.have.iter().flatten().map(|a| a.delivered_ns).max();
            let ready_at = ready_at.filter(|&at| at > 0);
            if allowed && arrived && ready_at.is_none_or(|at| at <= unix_now_ns()) {
                break;
            }
            let until = if allowed { ready_at } else { None };
            host.wait_until(self.world, &self.ports.inbox, &self.guard, until)
                .await?;
            self.after_wake()?;
        }
        self.waiting_for_peers_since_resume = false;
        if step_start || self.recorded_step.is_none() {
            let published = self.have.iter().flatten().map(|a| a.published_ns);
            let step = self.integration.step_of(self.round);
            self.peer_states
                .record_round(step.0, published, unix_now_ns());
            self.recorded_step = Some(step);
        }
        self.round_times
            .ready(self.ports.inbox.sleeps().wrapping_sub(sleeps));
        Ok(Inputs::Ready)
    }

    /// `latest`: waits at the start of step `step` (at t) for the horizon and, before the
    /// first step, a state of every peer; then holds the newest state of each peer its link
    /// has delivered, and records them.
    async fn await_step(&mut self, (step, t): (u64, f64), host: &Host) -> Result<Inputs, Failure> {
        self.round_times.waiting();
        let sleeps = self.ports.inbox.sleeps();
        loop {
            let clock = self.world.poll()?;
            if Phase::from_u32(clock.phase) == Phase::Stop {
                return Ok(Inputs::Stop);
            }
            self.peer_states.receive(&self.ports.peers)?;
            let now = unix_now_ns();
            let heard = self.peer_states.take_delivered(now, &mut self.positions);
            let allowed = self.allowed(&clock);
            if allowed && heard {
                self.peer_states.record_held(now);
                break;
            }
            let until = match allowed {
                true => self.peer_states.next_arrival(),
                false => None,
            };
            host.wait_until(self.world, &self.ports.inbox, &self.guard, until)
                .await?;
            self.after_wake()?;
        }
        self.waiting_for_peers_since_resume = false;
        self.recorded_step = Some((step, t));
        self.round_times
            .ready(self.ports.inbox.sleeps().wrapping_sub(sleeps));
        Ok(Inputs::Ready)
    }

    /// Whether the world lets this agent compute its round (before the horizon, the run not
    /// over for it); when not, it makes sure the monitor knows there is work.
    fn allowed(&mut self, clock: &Clock) -> bool {
        let allowed = !self.done && self.round < self.final_round && self.round < clock.horizon;
        if !allowed && self.horizon_notified != self.round {
            self.ports.wake_monitor();
            self.horizon_notified = self.round;
        }
        allowed
    }

    /// Reads the states labelled `round` that have arrived since the last look.
    fn receive_peers(&mut self) -> Result<(), Failure> {
        let peer_states = &self.peer_states;
        for (p, got) in self.ports.peers.iter().zip(self.have.iter_mut()) {
            if got.is_none() {
                *got = self
                    .ports
                    .receive_peer(p, self.round, &mut self.positions[p.index])?
                    .map(|s| Arrived {
                        error: s.error,
                        published_ns: s.published_unix_ns,
                        delivered_ns: peer_states.delivery(p.index, s.round, s.published_unix_ns),
                    });
            }
        }
        Ok(())
    }

    /// What a wake-up may ask besides the inputs: connections, a state again.
    fn after_wake(&mut self) -> Result<(), Failure> {
        self.ports.update_connections();
        if self.ports.inbox.take_resend_request()
            && let Some(header) = &self.last_sent
        {
            self.ports
                .publish_again(header, &self.positions[self.k], &self.vel)?;
            self.ports.wake_peers();
            self.ports.wake_monitor();
        }
        // Across hosts a resumed agent's peers may have published their states of its
        // first round before it subscribed: ask them again until they are here.
        if self.ports.spread && self.waiting_for_peers_since_resume {
            self.resend_requests.ask(
                self.ports
                    .peers
                    .iter()
                    .zip(&self.have)
                    .filter(|(_, got)| got.is_none())
                    .map(|(p, _)| &p.notifier),
            );
        }
        Ok(())
    }

    /// This swarm's evaluation at the round's positions, into `vel` (None in a round that
    /// evaluates nothing).
    fn evaluate(&mut self) -> Option<SwarmEval> {
        if !self.integration.evaluates(self.round) {
            return None;
        }
        let k = self.k;
        if self.null_controller {
            // No model work: velocities stay zero; T is O(n) and keeps the header meaningful.
            let c = self.model.centre(k, &self.positions[k]);
            return Some(SwarmEval {
                centroid: c.centroid,
                t: c.t,
                s: 0.0,
                min_q: f64::INFINITY,
                min_w: f64::INFINITY,
                min_o: f64::INFINITY,
                gap_q: f64::INFINITY,
                gap_w: f64::INFINITY,
                gap_o: f64::INFINITY,
            });
        }
        self.centres.clear();
        self.centres.extend(
            self.positions
                .iter()
                .enumerate()
                .map(|(l, p)| self.model.centre(l, p)),
        );
        let own = self.own_part.take().unwrap_or_else(|| {
            self.model
                .eval_own(k, &self.positions[k], self.centres[k], &mut self.grad)
        });
        let eval = self
            .model
            .finish_swarm(k, &self.positions, &self.centres, own, &mut self.grad);
        self.model
            .gradient_to_velocity(k, &self.grad, &mut self.vel);
        Some(eval)
    }

    /// Advances the integration by the round: the next state into `next`, and its label.
    fn advance(&mut self, eval: Option<&SwarmEval>) -> Option<Label> {
        for (p, e) in self.ports.peers.iter().zip(&self.have) {
            self.errors[p.index] = e.map_or(f64::NAN, |a| a.error);
        }
        let label = self.integration.advance(
            self.round,
            eval,
            &self.positions[self.k],
            &mut self.vel,
            &mut self.errors,
            &mut self.next,
        );
        self.have.fill(None);
        label
    }

    /// Publishes the next state (labelled `round`, which has just been counted) unless a
    /// fault drops it, and wakes whoever waits for it; whether it published.
    async fn publish(
        &mut self,
        label: &Label,
        eval: Option<&SwarmEval>,
        host: &Host,
    ) -> Result<bool, Failure> {
        let tamper = match self.faults.on_state(label, &mut self.next) {
            Fate::Publish(tamper) => tamper,
            Fate::Drop => {
                // The publish is lost and this agent hangs as if it never completed: the
                // world must notice the stall and have the state recomputed from shared
                // memory.
                self.done = true;
                return Ok(false);
            }
        };
        if label.stage == 0 {
            self.end_step(label, host).await?;
        }
        let out = Outgoing {
            pos: &self.next,
            vel: &self.vel,
            eval,
            tamper,
            deadline_misses: self.deadline_misses,
        };
        let sent = self
            .ports
            .publish_state(self.model, self.round, label, out)?;
        self.last_sent = Some(sent.header);
        std::mem::swap(&mut self.positions[self.k], &mut self.next);
        // Only the state that completes the round wakes anyone: until then no peer, nor the
        // monitor, has all it waits for.
        if !sent.completes_round {
            return Ok(true);
        }
        self.ports.wake_peers();
        if self.round.is_multiple_of(self.notify_every)
            || self.round >= self.world.clock.horizon
            || self.round == self.final_round
        {
            self.ports.wake_monitor();
        }
        Ok(true)
    }

    /// The state labelled `label` ends a step. In a paced run it goes out when its time is
    /// due — a state at t exists at t — or, late, counts a miss; the step's inputs go out
    /// before it.
    async fn end_step(&mut self, label: &Label, host: &Host) -> Result<(), Failure> {
        if let Some(due) = self.pace.due(label.t) {
            if unix_now_ns() > due {
                self.deadline_misses += 1;
            } else {
                self.hold_until(due, host).await?;
            }
        }
        if let Some(step) = self.recorded_step.take()
            && !self.ports.peers.is_empty()
        {
            self.ports.publish_inputs(step, self.peer_states.record())?;
        }
        Ok(())
    }

    /// Sleeps until `due` (Unix ns), answering what wakes it meanwhile.
    async fn hold_until(&mut self, due: u64, host: &Host) -> Result<(), Failure> {
        while unix_now_ns() < due {
            host.wait_until(self.world, &self.ports.inbox, &self.guard, Some(due))
                .await?;
            self.after_wake()?;
        }
        Ok(())
    }

    /// The world stopped the run: the round times and the trace, if asked for.
    fn stop(&mut self) -> CommandResult {
        self.round_times.report(&self.ports.name);
        if let Some(path) = self.round_times_file {
            self.round_times.write_laps(path)?;
        }
        self.round_times.finish_trace()?;
        Ok(exit::OK)
    }
}
