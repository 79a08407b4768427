//! The monitor's main loop: await each label, collect every swarm's sample of it, hand each
//! completed step to the [`Logger`], and tell the world how far the logs go, until the run
//! stops. Alongside, what the agents computed each step with goes to `inputs.csv`.
//!
//! In a `latest` run the agents publish only the states that end their steps, and compute
//! with held peer states, so their S_k are not the joint state's: the monitor evaluates the
//! model at every step's joint positions itself.

use std::time::Instant;

use iceoryx2::waitset::WaitSetGuard;
use lbcs::error::{Context, Failure, exit};
use lbcs::integrate::{self, AdaptiveClock, NextTrial, TrialEnd};
use lbcs::join::{self, ResendRequests, WorldLink};
use lbcs::model::SwarmPositions;
use lbcs::protocol::{
    Clock, PROGRESS_ABORT, PROGRESS_FINISHED, Phase, Progress, StateHeader, StopReason,
};
use lbcs::rundir::{InputsLog, RunLog};
use lbcs::scenario::{Coupling, Resolved};
use lbcs::transport::{self, StateSubscriber, Svc};
use serde_json::json;

use crate::logger::Logger;
use crate::ports::Ports;
use crate::resume::Cursor;
use crate::timeline::Timeline;
use crate::verify::{Published, Verifier};

/// Why the monitor stopped following the run.
pub enum Stop {
    /// The world stopped the run, for this reason.
    World(StopReason),
    /// The monitor was terminated by a signal.
    Terminated,
    /// The world went away without stopping the run.
    WorldLost,
}

/// What is left when the monitor stops following: for the summary.
pub struct Followed {
    pub stop: Stop,
    pub log: RunLog,
    pub progress: Progress,
    /// dopri5 only: the step controller's counts.
    pub adaptive: Option<AdaptiveClock>,
    /// Why the run must stop when it is not a violation (a dopri5 step size underflow).
    pub abort_reason: String,
    /// The world's latest clock.
    pub clock: Clock,
    /// The monitor's track of the timeline (`--trace`).
    pub timeline: Timeline,
    /// Steps the agents finished late, all swarms together.
    pub deadline_misses: u64,
    /// When the last step was logged (Unix ns; 0 if none was).
    pub last_logged_unix_ns: u64,
}

/// The samples of the label being collected, and the positions of a step whose evaluation
/// arrives with the next label.
struct Samples {
    positions: Vec<SwarmPositions>,
    /// The velocities of the sample that carries the evaluation of the step being logged.
    velocities: Vec<SwarmPositions>,
    have: Vec<Option<StateHeader>>,
    pending_positions: Vec<SwarmPositions>,
    /// The digests the agents published with `pending_positions`.
    pending_digests: Vec<u64>,
    /// The digests of the step being logged, and the headers of a label once handed back:
    /// reused, since a label is collected every round.
    digests: Vec<u64>,
    spare_headers: Vec<StateHeader>,
}

impl Samples {
    fn new(start: &[SwarmPositions]) -> Self {
        Samples {
            positions: start.to_vec(),
            velocities: start
                .iter()
                .map(|p| SwarmPositions::zeros(p.len()))
                .collect(),
            have: vec![None; start.len()],
            pending_positions: start.to_vec(),
            pending_digests: vec![0; start.len()],
            digests: Vec::with_capacity(start.len()),
            spare_headers: Vec::with_capacity(start.len()),
        }
    }

    /// Takes back the headers [`Samples::collect`] gave, for the next label.
    fn recycle(&mut self, headers: Vec<StateHeader>) {
        self.spare_headers = headers;
    }

    /// The digests of `headers`, in swarm order, into [`Samples::digests`].
    fn take_digests(&mut self, headers: &[StateHeader]) {
        self.digests.clear();
        self.digests.extend(headers.iter().map(|h| h.digest));
    }

    /// Reads the sample labelled `label` of every swarm not yet read; once all are there, their
    /// headers (and the next label's collection starts afresh). Only step starts are logged:
    /// other stages need no copy of the positions.
    fn collect(
        &mut self,
        subscribers: &[StateSubscriber],
        label: u64,
        step_start: bool,
        want_velocities: bool,
    ) -> Result<Option<Vec<StateHeader>>, Failure> {
        for (k, got) in self.have.iter_mut().enumerate() {
            if got.is_none() {
                let (pos, vel) = (&mut self.positions[k], &mut self.velocities[k]);
                *got = transport::receive_label_with(&subscribers[k], k, label, |_, payload| {
                    if step_start {
                        transport::positions_from(payload, pos);
                    }
                    if want_velocities {
                        transport::velocities_from(payload, vel);
                    }
                })?;
            }
        }
        if !self.have.iter().all(Option::is_some) {
            return Ok(None);
        }
        let mut headers = std::mem::take(&mut self.spare_headers);
        headers.clear();
        headers.extend(self.have.iter().flatten().copied());
        self.have.fill(None);
        Ok(Some(headers))
    }
}

/// The monitor following a run, round by round.
pub struct Follower<'a> {
    ports: &'a Ports,
    world: WorldLink,
    logger: Logger<'a>,
    cursor: Cursor,
    dt: f64,
    spread_over_hosts: bool,
    samples: Samples,
    /// A step whose evaluation arrives with the next label (the headers of label r + 1 carry
    /// what the agents computed at the positions of label r): its step and t.
    pending: Option<(u64, f64)>,
    /// Why the run must stop when it is not a violation (a dopri5 step size underflow).
    abort_reason: String,
    /// The progress the world was last woken for.
    notified: Progress,
    /// When the monitor last said it is ready (runs spread over hosts).
    announced: Instant,
    resend_requests: ResendRequests,
    timeline: Timeline,
    inputs: InputsLog,
    coupling: Coupling,
    names: Vec<String>,
    /// Each swarm's count of late steps as its latest logged state says.
    misses: Vec<u64>,
    last_logged_unix_ns: u64,
}

impl<'a> Follower<'a> {
    pub fn new(
        r: &'a Resolved,
        ports: &'a Ports,
        world: WorldLink,
        (log, inputs): (RunLog, InputsLog),
        cursor: Cursor,
        spread_over_hosts: bool,
    ) -> Self {
        let verify_every = r.scenario.monitor.verify_every.unwrap_or(1);
        let logger = Logger::new(Verifier::new(&r.model, verify_every), log, &cursor);
        Follower {
            ports,
            world,
            notified: logger.progress,
            logger,
            cursor,
            dt: r.scenario.time.dt,
            spread_over_hosts,
            samples: Samples::new(&r.start),
            pending: None,
            abort_reason: String::new(),
            announced: Instant::now(),
            resend_requests: ResendRequests::default(),
            timeline: Timeline::new(false),
            inputs,
            coupling: r.scenario.time.coupling,
            names: r.scenario.swarm.iter().map(|s| s.name.clone()).collect(),
            misses: vec![0; r.scenario.swarm.len()],
            last_logged_unix_ns: 0,
        }
    }

    /// A follower that believes what the agents say about their swarms (benchmarks only,
    /// `--trust-agents`: the monitor's cost without its own checks).
    pub fn trusting_agents(mut self, trust: bool) -> Self {
        if trust {
            self.logger = self.logger.trusting_agents();
        }
        self
    }

    /// A follower that keeps its track of the run's timeline (`--trace`).
    pub fn traced(mut self, traced: bool) -> Self {
        self.timeline = Timeline::new(traced);
        self
    }

    /// Says the monitor is ready, then logs the run until it stops.
    pub fn follow(mut self, guard: &WaitSetGuard<'_, '_, Svc>) -> Result<Followed, Failure> {
        self.ports.publish(self.logger.progress);
        self.world.notify_world();
        let stop = loop {
            self.timeline.turn();
            let before = self.logger.progress;
            if !self.logger.is_done() {
                match self.coupling {
                    Coupling::Lockstep => self.log_rounds()?,
                    Coupling::Latest => self.log_latest_steps()?,
                }
            }
            self.record_inputs()?;
            let logged = self.logger.progress != before;
            if logged {
                self.last_logged_unix_ns = lbcs::impairment::unix_now_ns();
                self.report_progress()?;
            }
            self.timeline.logged(logged, &self.logger.progress);
            if let Some(reason) = self.look_at_clock()? {
                break Stop::World(reason);
            }
            if self.logger.progress.next_round == self.cursor.first_round {
                self.resend_requests
                    .ask(self.ports.missing(&self.samples.have));
            }
            let woke = self.world.wait(&self.ports.inbox, guard);
            self.timeline.waited();
            match woke {
                Ok(_) => {}
                Err(f) if f.code == exit::INTERRUPTED => break Stop::Terminated,
                Err(f) if f.code == exit::RUNTIME_FAULT => {
                    let event = json!({"kind": "world_lost", "message": f.message});
                    let _ = self.logger.log().event(&event);
                    break Stop::WorldLost;
                }
                Err(f) => return Err(f),
            }
        };
        if let Some((step, t)) = self.pending.take() {
            // Stopped before the next label arrived: evaluate the last step received here.
            let s = &self.samples;
            self.logger
                .log_evaluated(step, t, &s.pending_positions, &s.pending_digests)?;
            self.logger.flush()?;
        }
        self.record_inputs()?;
        self.inputs.flush()?;
        let incomplete = self.inputs.incomplete();
        if let Some(first) = incomplete.first() {
            tracing::debug!(
                "inputs.csv: the records of {} steps from step {first} on are incomplete (the run stopped before every agent computed them)",
                incomplete.len()
            );
        }
        let (log, progress) = self.logger.into_parts();
        Ok(Followed {
            stop,
            log,
            progress,
            adaptive: self.cursor.adaptive,
            abort_reason: self.abort_reason,
            clock: self.world.clock,
            timeline: self.timeline,
            deadline_misses: self.misses.iter().sum(),
            last_logged_unix_ns: self.last_logged_unix_ns,
        })
    }

    /// `latest`: logs every step all swarms have published, in order, from the monitor's
    /// own evaluation of the joint state.
    fn log_latest_steps(&mut self) -> Result<(), Failure> {
        let per = self.cursor.rounds_per_step;
        loop {
            let label = self.logger.progress.next_round.next_multiple_of(per);
            let Some(headers) = self
                .samples
                .collect(&self.ports.swarms, label, true, false)?
            else {
                return Ok(());
            };
            let step = label / per;
            let t = integrate::step_time(step, self.dt);
            self.note_deadline_misses(step, t, &headers)?;
            self.samples.take_digests(&headers);
            let s = &self.samples;
            self.logger
                .log_evaluated(step, t, &s.positions, &s.digests)?;
            self.samples.recycle(headers);
            let final_round = self.world.clock.final_round;
            let progress = &mut self.logger.progress;
            progress.next_round = label + 1;
            if label >= final_round && progress.flags & PROGRESS_ABORT == 0 {
                progress.flags |= PROGRESS_FINISHED;
            }
            if self.logger.is_done() {
                return Ok(());
            }
        }
    }

    /// Takes every agent's records of what its steps used into `inputs.csv`.
    fn record_inputs(&mut self) -> Result<(), Failure> {
        for (k, sub) in self.ports.inputs.iter().enumerate() {
            while let Some(sample) = sub
                .receive()
                .or_runtime_with(|| format!("cannot read the inputs of swarm {k}"))?
            {
                let h = *sample.user_header();
                self.inputs.record(h.step, h.t, k, sample.payload());
            }
        }
        self.inputs.write_before(self.logger.progress.step)
    }

    /// Logs a `deadline_miss` event for each swarm whose agents finished steps late since its
    /// last logged state (`headers`: every swarm's state of step `step`, at t).
    fn note_deadline_misses(
        &mut self,
        step: u64,
        t: f64,
        headers: &[StateHeader],
    ) -> Result<(), Failure> {
        for (k, h) in headers.iter().enumerate() {
            if h.deadline_misses > self.misses[k] {
                let event = json!({
                    "kind": "deadline_miss",
                    "step": step,
                    "t": t,
                    "agent": format!("agent:{}", self.names[k]),
                    "missed": h.deadline_misses - self.misses[k],
                    "message": format!("agent `{}` finished {} step(s) after they were due", self.names[k], h.deadline_misses - self.misses[k]),
                });
                self.logger.log().event(&event)?;
                self.misses[k] = h.deadline_misses;
            }
        }
        Ok(())
    }

    /// Logs every round that all swarms have published, in order.
    fn log_rounds(&mut self) -> Result<(), Failure> {
        loop {
            let label = self.logger.progress.next_round;
            let step_start = label.is_multiple_of(self.cursor.rounds_per_step);
            // A dopri5 step end (label > 0) carries the evaluation at its own positions:
            // its velocities are k7, computed there in stage 6.
            let carries_own = self.cursor.adaptive.is_some() && step_start && label > 0;
            let want_velocities = self.pending.is_some() || carries_own;
            let Some(headers) =
                self.samples
                    .collect(&self.ports.swarms, label, step_start, want_velocities)?
            else {
                return Ok(());
            };
            if let Some((step, t)) = self.pending.take() {
                let s = &self.samples;
                let published = Published {
                    positions: &s.pending_positions,
                    digests: &s.pending_digests,
                    evaluation: &headers,
                    velocities: &s.velocities,
                };
                if self.logger.log_published(step, t, &published, false)? {
                    // The violation belongs to the previous label: stop there, as when
                    // the evaluation was the monitor's own.
                    self.logger.progress.next_round = label;
                    return Ok(());
                }
            }
            if step_start {
                let (step, t) = (headers[0].step, headers[0].t);
                self.note_deadline_misses(step, t, &headers)?;
            }
            let completed = if step_start {
                self.step_end(label, &headers)?
            } else {
                None
            };
            let final_round = self.world.clock.final_round;
            let last_fixed =
                self.cursor.adaptive.is_none() && label >= final_round && final_round > 0;
            if let Some((step, t)) = completed {
                self.log_completed(step, t, carries_own, last_fixed, &headers)?;
            }
            let progress = &mut self.logger.progress;
            if !self.abort_reason.is_empty() {
                progress.flags |= PROGRESS_ABORT;
            }
            progress.next_round = label + 1;
            if last_fixed && progress.flags & PROGRESS_ABORT == 0 {
                progress.flags |= PROGRESS_FINISHED;
            }
            self.samples.recycle(headers);
            if self.logger.is_done() {
                return Ok(());
            }
        }
    }

    /// The step that `label`, a step start, completes, if any, by the same rules as the
    /// agents: every label of a fixed-step run; for dopri5 the end of an accepted trial (the
    /// end of a rejected one completes none), and label 0, where the first trial begins.
    fn step_end(
        &mut self,
        label: u64,
        headers: &[StateHeader],
    ) -> Result<Option<(u64, f64)>, Failure> {
        let Some(clock) = self.cursor.adaptive.as_mut() else {
            let step = label / self.cursor.rounds_per_step;
            return Ok(Some((step, integrate::step_time(step, self.dt))));
        };
        if label == 0 {
            if let Err(why) = clock.begin_trial() {
                self.abort_reason = why;
            }
            return Ok(Some((0, 0.0)));
        }
        let turn = clock.turn(headers.iter().map(|h| h.error));
        self.logger.log_trial(&turn)?;
        match turn.next {
            NextTrial::Begun(_) => {}
            NextTrial::Finished => self.logger.progress.flags |= PROGRESS_FINISHED,
            NextTrial::Underflow(why) => self.abort_reason = why,
        }
        Ok(match turn.end {
            TrialEnd::Accepted { step, t } => Some((step, t)),
            TrialEnd::Rejected => None,
        })
    }

    /// Logs the completed step `step` at t — now if its evaluation is at hand, else once the
    /// next label brings it.
    fn log_completed(
        &mut self,
        step: u64,
        t: f64,
        carries_own: bool,
        last_fixed: bool,
        headers: &[StateHeader],
    ) -> Result<(), Failure> {
        let s = &mut self.samples;
        s.take_digests(headers);
        let aborted = if carries_own {
            let published = Published {
                positions: &s.positions,
                digests: &s.digests,
                evaluation: headers,
                velocities: &s.velocities,
            };
            let last = self.logger.progress.flags & PROGRESS_FINISHED != 0;
            self.logger.log_published(step, t, &published, last)?
        } else if last_fixed || !self.abort_reason.is_empty() {
            // No agent evaluates these positions (the run ends here): the one full
            // evaluation of the run in the monitor.
            self.logger
                .log_evaluated(step, t, &s.positions, &s.digests)?
        } else {
            self.pending = Some((step, t));
            std::mem::swap(&mut s.positions, &mut s.pending_positions);
            std::mem::swap(&mut s.digests, &mut s.pending_digests);
            false
        };
        if aborted {
            // A violation outranks whatever the step controller said next.
            self.abort_reason.clear();
        }
        Ok(())
    }

    /// Publishes the progress and wakes the world when it needs to know.
    fn report_progress(&mut self) -> Result<(), Failure> {
        // The world moves the horizon from this progress, but waking it for every few
        // rounds logged would put it (and its wake-ups) on the agents' critical path. It
        // needs a wake when half a window more is logged, when the monitor has caught
        // up with the horizon (agents wait there), or when a flag changed.
        let progress = self.logger.progress;
        let clock = &self.world.clock;
        let half_window = u64::from(clock.window / 2).max(1);
        if progress.flags != self.notified.flags
            || progress.next_round >= self.notified.next_round + half_window
            || progress.next_round > clock.horizon
        {
            // A published progress lets the agents run a window past it, so the logs
            // must be in their files up to it first: a restarted monitor logs on from the
            // states still in shared memory, which reach back only about a window.
            self.logger.flush()?;
            self.inputs.flush()?;
            self.ports.publish(progress);
            self.world.notify_world();
            self.notified = progress;
        }
        Ok(())
    }

    /// Reads the world's clock: why the run stopped, if it did.
    fn look_at_clock(&mut self) -> Result<Option<StopReason>, Failure> {
        let clock = self.world.poll()?;
        match Phase::from_u32(clock.phase) {
            Phase::Stop => return Ok(Some(StopReason::from_u32(clock.stop_reason))),
            // No history crosses a link between hosts: say again that this monitor is ready
            // until the world starts the run.
            Phase::Joining
                if self.spread_over_hosts && self.announced.elapsed() >= join::ANNOUNCE_PERIOD =>
            {
                self.ports.publish(self.logger.progress);
                self.world.notify_world();
                self.announced = Instant::now();
            }
            _ => {}
        }
        Ok(None)
    }
}
