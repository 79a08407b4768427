//! A successor's recovery: it receives the world's hand-over of its lost predecessor's latest
//! samples, restores the integration from them, and publishes the hand-over again so that
//! its own publisher's history holds what the predecessor's did.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use iceoryx2::waitset::WaitSetGuard;
use lbcs::error::{Context, Failure};
use lbcs::integrate::Integrator;
use lbcs::integrate::{self, ClockCheckpoint, FixedStepper, SwarmTrial};
use lbcs::join::WorldLink;
use lbcs::model::SwarmPositions;
use lbcs::protocol::{Individual, InputsHeader, PeerInput, StateHeader, TrialHeader};
use lbcs::scenario::Resolved;
use lbcs::transport::{self, Svc};

use crate::host::Host;
use crate::integration::{Adaptive, Integration};
use crate::ports::{Ports, Recovery};
use crate::rounds::Standing;

type StateSample = (StateHeader, Vec<Individual>);
type TrialSample = (TrialHeader, Vec<Individual>);

/// Takes over from a lost predecessor: waits for the world's hand-over (up to `deadline`
/// across hosts), restores the integration and publishes the hand-over again.
pub async fn take_over(
    r: &Resolved,
    ports: &Ports,
    recovery: &Recovery,
    link: (&mut WorldLink, &WaitSetGuard<'_, '_, Svc>, &Host),
    deadline: Duration,
) -> Result<Standing, Failure> {
    let (mut hand_over, restored) = receive(r, ports, recovery, link, deadline).await?;
    // The world publishes the records before the states, so they are in by now.
    hand_over.drain(recovery)?;
    let last_sent = hand_over.publish_again(ports)?;
    ports.wake_peers();
    ports.wake_monitor();
    tracing::info!("agent `{}` resumes at round {}", ports.name, restored.round);
    let mut positions = r.start.clone();
    positions[ports.k] = restored.own;
    Ok(Standing {
        integration: restored.integration,
        positions,
        vel: restored.vel,
        round: restored.round,
        last_sent,
        done: false,
    })
}

/// The world's hand-over as received so far, in the order received.
#[derive(Default)]
struct HandOver {
    states: Vec<StateSample>,
    trials: Vec<TrialSample>,
    /// The predecessor's latest records, the latest of each step.
    records: VecDeque<(InputsHeader, Vec<PeerInput>)>,
}

/// The integration rebuilt from a hand-over, with this swarm's latest positions and
/// velocities and its label, the round to compute next.
struct Restored {
    integration: Integration,
    own: SwarmPositions,
    vel: SwarmPositions,
    round: u64,
}

/// Receives the hand-over until it is complete and restores the integration from it.
async fn receive(
    r: &Resolved,
    ports: &Ports,
    recovery: &Recovery,
    (world, guard, host): (&mut WorldLink, &WaitSetGuard<'_, '_, Svc>, &Host),
    deadline: Duration,
) -> Result<(HandOver, Restored), Failure> {
    let spread = ports.spread;
    let mut hand_over = HandOver::default();
    let waited = Instant::now();
    loop {
        hand_over.drain(recovery)?;
        if hand_over.is_complete(spread, recovery.trials.is_some()) {
            match hand_over.restore(Integration::new(r, ports.k)) {
                Ok(restored) => return Ok((hand_over, restored)),
                // Across hosts a later send of the hand-over may bring what is missing.
                Err(f) if !spread || waited.elapsed() >= deadline => return Err(f),
                Err(_) => {}
            }
        }
        if spread && waited.elapsed() >= deadline {
            return Err(Failure::runtime(format!(
                "error: no complete hand-over of swarm `{}` arrived within {} ms\n  fix: check that `lbcs-world link` runs on this host and on the world's",
                ports.name,
                deadline.as_millis()
            )));
        }
        // The world's and the peers' publishers deliver history when they next look.
        world.notify_world();
        ports.wake_peers();
        let wake = host
            .wait_for(&ports.inbox, guard, Duration::from_millis(20))
            .await?;
        world.check_wake(wake)?;
    }
}

impl HandOver {
    /// Takes in what the world has handed over since the last look.
    fn drain(&mut self, recovery: &Recovery) -> Result<(), Failure> {
        while let Some(s) = recovery
            .states
            .receive()
            .or_runtime("cannot read the recovery")?
        {
            self.states.push((*s.user_header(), s.payload().to_vec()));
        }
        transport::drain_records(&recovery.records, &mut self.records, usize::MAX);
        if let Some(t) = &recovery.trials {
            while let Some(s) = t.receive().or_runtime("cannot read the trial recovery")? {
                self.trials.push((*s.user_header(), s.payload().to_vec()));
            }
        }
        Ok(())
    }

    /// Whether the hand-over holds all it will (`with_trials`: dopri5, whose checkpoints
    /// come too).
    fn is_complete(&self, spread: bool, with_trials: bool) -> bool {
        // A dopri5 predecessor that got past its start sample left trial checkpoints too.
        let last = self.states.iter().map(|(h, _)| h.round).max();
        let need_trials = with_trials && last.is_some_and(|l| l > 0);
        // Across hosts the world sends its hand-over again and again, each time oldest
        // first, since no history crosses a link and the first sends may be lost. Only a
        // label that does not follow its predecessor (a new send beginning) proves that
        // the latest label was seen; until then the samples may stop short of it.
        match spread {
            true => burst_seen(&self.states),
            false => last.is_some() && (!need_trials || !self.trials.is_empty()),
        }
    }

    /// Rebuilds the state of a lost predecessor from its latest published samples: the step
    /// in progress from its start (the start sample, or for dopri5 the trial's checkpoint)
    /// and the stage velocities published since, up to the latest sample, whose label is the
    /// round to compute next.
    fn restore(&self, mut integration: Integration) -> Result<Restored, Failure> {
        let states = ByLabel::of(&self.states)?;
        match &mut integration {
            Integration::Fixed {
                method, stepper, ..
            } => restore_fixed_step(*method, stepper, &states)?,
            // Only the start sample: the run's first round is next, from a fresh stepper.
            Integration::Adaptive(_) if states.last == 0 => {}
            Integration::Adaptive(a) => restore_trial(a, &states, &self.trials)?,
        }
        let latest = &states.sample(states.last)?.1;
        Ok(Restored {
            integration,
            own: positions(latest),
            vel: velocities(latest),
            round: states.last,
        })
    }

    /// Publishes the whole hand-over again, oldest first, and returns the latest header sent.
    fn publish_again(&self, ports: &Ports) -> Result<Option<StateHeader>, Failure> {
        // So that this publisher's history holds what the predecessor's did. A kill during a
        // send can leave the last state delivered to some subscribers only; a peer is up to
        // a round behind (it publishes round r + 1 only with every state r in hand); a
        // monitor resumes up to a window and a step back. Those that restarted too subscribe
        // anew and find only what this publisher holds. A subscriber that has a state skips
        // its copy as an older label.
        // The records first: a monitor that has a state has the record of the step it ended.
        for (header, payload) in &self.records {
            ports.publish_record_copy(header, payload)?;
        }
        let mut handed_over: Vec<&StateSample> = self.states.iter().collect();
        handed_over.sort_by_key(|(h, _)| h.round);
        handed_over.dedup_by_key(|(h, _)| h.round);
        let mut last_sent = None;
        for (header, payload) in handed_over {
            ports.publish_copy(header, payload)?;
            last_sent = Some(*header);
        }
        Ok(last_sent)
    }
}

/// Whether `samples` (in the order received) hold the start of a send after another: a label
/// that does not follow the one before it.
fn burst_seen(samples: &[StateSample]) -> bool {
    samples.windows(2).any(|w| w[1].0.round <= w[0].0.round)
}

/// The handed-over states by label, and the latest label.
struct ByLabel<'a> {
    by_label: BTreeMap<u64, &'a StateSample>,
    last: u64,
}

impl<'a> ByLabel<'a> {
    fn of(samples: &'a [StateSample]) -> Result<Self, Failure> {
        let by_label: BTreeMap<u64, &StateSample> =
            samples.iter().map(|s| (s.0.round, s)).collect();
        let (&last, _) = by_label
            .last_key_value()
            .ok_or_else(|| Failure::runtime("error: nothing to resume from"))?;
        Ok(ByLabel { by_label, last })
    }

    fn sample(&self, label: u64) -> Result<&'a StateSample, Failure> {
        self.by_label.get(&label).copied().ok_or_else(|| {
            Failure::runtime(format!(
                "error: cannot resume at round {}: state {label} is no longer in shared memory",
                self.last
            ))
        })
    }
}

/// A fixed-step method: the step in progress from its start sample and the stage velocities.
fn restore_fixed_step(
    method: Integrator,
    stepper: &mut FixedStepper,
    states: &ByLabel,
) -> Result<(), Failure> {
    let last = states.last;
    let per = integrate::rounds_per_step(method);
    let start = last - last % per;
    let x0 = positions(&states.sample(start)?.1);
    // The sample labelled s + 1 carries the velocity computed at stage s.
    let ks: Vec<SwarmPositions> = (start + 1..=last)
        .map(|l| states.sample(l).map(|s| velocities(&s.1)))
        .collect::<Result<_, _>>()?;
    stepper.restore(&x0, &ks.iter().collect::<Vec<_>>());
    Ok(())
}

/// dopri5: the trial in progress from its checkpoint and the stages published since, the
/// clock as the checkpoint holds it, and the trial's standing in D and error so far.
fn restore_trial(
    a: &mut Adaptive,
    states: &ByLabel,
    trials: &[TrialSample],
) -> Result<(), Failure> {
    let last = states.last;
    let per = integrate::rounds_per_step(Integrator::Dopri5);
    // The decision round that began the trial `last` belongs to.
    let begun = (last - 1) / per * per;
    let (checkpoint, start) = trials
        .iter()
        .find(|(h, _)| h.round == begun)
        .ok_or_else(|| {
            Failure::runtime(format!(
                "error: cannot resume at round {last}: the checkpoint of trial round {begun} is no longer in shared memory"
            ))
        })?;
    restore_stages(a, states, begun, start)?;
    a.clock.restore(&clock_checkpoint(checkpoint));
    a.t0 = checkpoint.t;
    a.h = checkpoint.h;
    a.trial = trial_so_far(states, begun)?;
    a.own_error = if last == begun + per {
        states.sample(last)?.0.error
    } else {
        0.0
    };
    Ok(())
}

/// dopri5: the stepper at the trial begun in round `begun`, from its start (the checkpoint's
/// positions and k1) and the stage velocities published since.
fn restore_stages(
    a: &mut Adaptive,
    states: &ByLabel,
    begun: u64,
    start: &[Individual],
) -> Result<(), Failure> {
    let last = states.last;
    // Stage q's velocity k_(q+1) is in the sample labelled begun + q + 1; k1 is the
    // checkpoint's.
    let mut ks = vec![velocities(start)];
    for l in begun + 2..=last {
        ks.push(velocities(&states.sample(l)?.1));
    }
    let end = match last >= begun + 6 {
        true => Some(positions(&states.sample(begun + 6)?.1)),
        false => None,
    };
    a.stepper.restore(
        &positions(start),
        &ks.iter().collect::<Vec<_>>(),
        end.as_ref(),
    );
    Ok(())
}

/// The clock as a trial's checkpoint holds it.
fn clock_checkpoint(checkpoint: &TrialHeader) -> ClockCheckpoint {
    ClockCheckpoint {
        t: checkpoint.t,
        h: checkpoint.h,
        last: checkpoint.last != 0,
        dt: checkpoint.dt,
        fac_old: checkpoint.fac_old,
        rejected_last: checkpoint.rejected_last != 0,
        step: checkpoint.step,
        accepted: checkpoint.accepted,
        rejected: checkpoint.rejected,
    }
}

/// Whether the stages of the trial begun in round `begun` stayed in D so far: each sample
/// after the trial's first carries the evaluation of a stage.
fn trial_so_far(states: &ByLabel, begun: u64) -> Result<SwarmTrial, Failure> {
    let mut trial = SwarmTrial::default();
    for l in begun + 2..=states.last {
        let h = &states.sample(l)?.0;
        // Only the collision sets enter the rule; the header's evaluation has no centroid.
        trial.observe(&h.previous_eval(Default::default()));
    }
    Ok(trial)
}

fn positions(p: &[Individual]) -> SwarmPositions {
    let mut s = SwarmPositions::zeros(0);
    transport::positions_from(p, &mut s);
    s
}

fn velocities(p: &[Individual]) -> SwarmPositions {
    let mut s = SwarmPositions::zeros(0);
    transport::velocities_from(p, &mut s);
    s
}
