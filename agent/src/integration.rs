//! One swarm's integration, round by round: the reference's steppers driven by labels, and
//! the labels (the header fields of a published state besides the fixed ones).

use lbcs::integrate::Integrator;
use lbcs::integrate::{
    self, AdaptiveClock, Dopri5Stepper, FixedStepper, NextTrial, SwarmTrial, TrialEnd,
};
use lbcs::model::{SwarmEval, SwarmPositions};
use lbcs::protocol::{LAYOUT_HASH, TrialHeader};

/// The header fields of a published state besides the fixed ones.
pub struct Label {
    pub step: u64,
    pub stage: u32,
    pub t: f64,
    pub dt: f64,
    /// T_k and S_k of the round that computed this state (NaN when it evaluated nothing).
    pub prev_t: f64,
    pub prev_s: f64,
    /// dopri5: this swarm's contribution to the trial's error norm.
    pub error: f64,
}

/// One swarm's integration, round by round: the reference's steppers, driven by labels.
// One value per agent process: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum Integration {
    Fixed {
        method: Integrator,
        dt: f64,
        stepper: FixedStepper,
    },
    Adaptive(Adaptive),
}

/// dopri5 in lockstep. A trial step takes seven rounds: stages 1–6 evaluate the controllers
/// at the stage positions (stage 6 at the candidate end point, whose velocity is k7 and, by
/// FSAL, the next step's k1); the seventh round, stage 0, evaluates nothing — its input
/// carries every swarm's error contribution in the headers, from which every agent (and the
/// monitor) takes the same decision with its own [`AdaptiveClock`].
pub struct Adaptive {
    pub k: usize,
    pub rtol: f64,
    pub atol: f64,
    pub stepper: Dopri5Stepper,
    pub clock: AdaptiveClock,
    /// Start time and size of the current trial.
    pub t0: f64,
    pub h: f64,
    /// Whether every stage of this trial stayed in the domain of L.
    pub trial: SwarmTrial,
    /// This swarm's error contribution to the trial that just ended.
    pub own_error: f64,
}

impl Integration {
    pub fn new(r: &lbcs::scenario::Resolved, k: usize) -> Self {
        let time = &r.scenario.time;
        match time.integrator {
            Integrator::Dopri5 => Integration::Adaptive(Adaptive {
                k,
                rtol: time.rtol,
                atol: time.atol,
                stepper: Dopri5Stepper::new(&r.start[k]),
                clock: AdaptiveClock::new(time.dt, time.t_end, time.rtol, time.atol),
                t0: 0.0,
                h: 0.0,
                trial: SwarmTrial::default(),
                own_error: 0.0,
            }),
            method => Integration::Fixed {
                method,
                dt: time.dt,
                stepper: FixedStepper::new(method, time.dt, &r.start[k]),
            },
        }
    }

    pub fn start_label(&self) -> Label {
        let dt = match self {
            Integration::Fixed { dt, .. } => *dt,
            Integration::Adaptive(_) => 0.0,
        };
        Label {
            step: 0,
            stage: 0,
            t: 0.0,
            dt,
            prev_t: f64::NAN,
            prev_s: f64::NAN,
            error: 0.0,
        }
    }

    /// dopri5, after the decision round `round` began a trial: the checkpoint to publish on
    /// `lbcs/swarm/<k>/trial` (header, start positions, k1).
    pub fn trial_checkpoint(
        &self,
        round: u64,
    ) -> Option<(TrialHeader, &SwarmPositions, &SwarmPositions)> {
        let Integration::Adaptive(a) = self else {
            return None;
        };
        if !round.is_multiple_of(integrate::rounds_per_step(Integrator::Dopri5)) {
            return None;
        }
        let c = a.clock.checkpoint()?;
        let header = TrialHeader {
            layout_hash: LAYOUT_HASH,
            round,
            step: c.step,
            accepted: c.accepted,
            rejected: c.rejected,
            swarm: a.k as u32,
            last: u32::from(c.last),
            rejected_last: u32::from(c.rejected_last),
            count: a.stepper.step_start().len() as u32,
            t: c.t,
            h: c.h,
            dt: c.dt,
            fac_old: c.fac_old,
        };
        Some((header, a.stepper.step_start(), a.stepper.k1()))
    }

    /// The step that round `round` computes and the time it starts at, when the round is
    /// the step's first evaluation (the fixed methods' stage 0, a dopri5 trial's stage 1):
    /// where a paced run waits for wall time, and where an agent records its inputs.
    pub fn step_start(&self, round: u64) -> Option<(u64, f64)> {
        match self {
            Integration::Fixed { method, dt, .. } => {
                let at = integrate::fixed_round_pos(*method, *dt, round);
                (at.stage == 0).then_some((at.step, at.t))
            }
            Integration::Adaptive(a) => (round % integrate::rounds_per_step(Integrator::Dopri5)
                == 1)
                .then_some((a.clock.step, a.t0)),
        }
    }

    /// The step round `round` belongs to, and the time it starts at.
    pub fn step_of(&self, round: u64) -> (u64, f64) {
        match self {
            Integration::Fixed { method, dt, .. } => {
                let step = integrate::fixed_round_pos(*method, *dt, round).step;
                (step, integrate::step_time(step, *dt))
            }
            Integration::Adaptive(a) => (a.clock.step, a.t0),
        }
    }

    pub fn evaluates(&self, round: u64) -> bool {
        match self {
            Integration::Fixed { .. } => true,
            Integration::Adaptive(_) => {
                round == 0 || !round.is_multiple_of(integrate::rounds_per_step(Integrator::Dopri5))
            }
        }
    }

    /// Round `round`: `eval` and `vel` are this swarm's evaluation at the round's positions
    /// (when [`Integration::evaluates`]), `errors` every swarm's error contribution from the
    /// round's headers (this swarm's own entry is filled in here). Writes the next state into
    /// `next` (and the velocity to publish into `vel`) and returns its label, or None when
    /// this swarm publishes nothing more.
    pub fn advance(
        &mut self,
        round: u64,
        eval: Option<&SwarmEval>,
        current: &SwarmPositions,
        vel: &mut SwarmPositions,
        errors: &mut [f64],
        next: &mut SwarmPositions,
    ) -> Option<Label> {
        let (prev_t, prev_s) = eval.map_or((f64::NAN, f64::NAN), |e| (e.t, e.s));
        match self {
            Integration::Fixed {
                method,
                dt,
                stepper,
            } => {
                let stage = integrate::fixed_round_pos(*method, *dt, round).stage;
                stepper.advance(stage, vel, next);
                let at = integrate::fixed_round_pos(*method, *dt, round + 1);
                Some(Label {
                    step: at.step,
                    stage: at.stage,
                    t: at.t,
                    dt: *dt,
                    prev_t,
                    prev_s,
                    error: 0.0,
                })
            }
            Integration::Adaptive(a) => {
                let stage = (round % integrate::rounds_per_step(Integrator::Dopri5)) as u32;
                if stage == 0 {
                    a.h = a.decide(round, vel, errors, next)?;
                    a.t0 = a.clock.t();
                    a.trial = SwarmTrial::default();
                    a.stepper.first_stage_positions(a.h, next);
                    return Some(a.label(1, prev_t, prev_s, 0.0));
                }
                let e = eval.expect("stages 1-6 evaluate");
                a.trial.observe(e);
                a.stepper.advance(stage, vel, a.h, next);
                if stage < 6 {
                    return Some(a.label(stage + 1, prev_t, prev_s, 0.0));
                }
                a.own_error = a.trial.error(&a.stepper, a.h, a.rtol, a.atol);
                // The trial's end: the candidate end point again, with k7 and the error.
                next.clone_from(current);
                Some(a.label(0, prev_t, prev_s, a.own_error))
            }
        }
    }
}

impl Adaptive {
    /// The decision round `round` (stage 0): ends the trial in progress with every swarm's
    /// contribution and begins the next one, whose size it returns; None when this swarm
    /// publishes nothing more (t_end reached, or a step size underflow).
    fn decide(
        &mut self,
        round: u64,
        vel: &mut SwarmPositions,
        errors: &mut [f64],
        next: &mut SwarmPositions,
    ) -> Option<f64> {
        if round == 0 {
            self.stepper.advance(0, vel, 0.0, next);
            // An underflow ends the run; the monitor finds it from the same headers.
            return self.clock.begin_trial().ok();
        }
        errors[self.k] = self.own_error;
        let turn = self.clock.turn(errors.iter().copied());
        if let TrialEnd::Accepted { .. } = turn.end {
            self.stepper.accept();
        }
        if matches!(turn.next, NextTrial::Finished) {
            return None;
        }
        vel.clone_from(self.stepper.k1());
        match turn.next {
            NextTrial::Begun(h) => Some(h),
            // An underflow ends the run; the monitor finds it from the same headers.
            _ => None,
        }
    }

    fn label(&self, stage: u32, prev_t: f64, prev_s: f64, error: f64) -> Label {
        let c = if stage == 0 {
            1.0
        } else {
            integrate::dp5::C[stage as usize]
        };
        Label {
            step: self.clock.step,
            stage,
            t: self.t0 + c * self.h,
            dt: self.h,
            prev_t,
            prev_s,
            error,
        }
    }
}
