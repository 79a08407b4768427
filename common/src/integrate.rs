//! Integrators as per-swarm steppers driven round by round.
//!
//! A *round* is one evaluation of the controllers (DESIGN §6). A stepper owns one swarm's
//! integration state; each round it receives that swarm's velocity at the current stage
//! positions and writes the positions of the next round. The reference drives one stepper per
//! swarm in one process, an agent drives only its own: the arithmetic is the same code, so
//! the bits are the same.

use serde::{Deserialize, Serialize};

use crate::model::{SwarmEval, SwarmPositions};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    Euler,
    Rk4,
    Dopri5,
}

impl Integrator {
    pub fn name(self) -> &'static str {
        match self {
            Integrator::Euler => "euler",
            Integrator::Rk4 => "rk4",
            Integrator::Dopri5 => "dopri5",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "euler" => Some(Integrator::Euler),
            "rk4" => Some(Integrator::Rk4),
            "dopri5" => Some(Integrator::Dopri5),
            _ => None,
        }
    }
}

/// One trial step of a dopri5 run: its index, start time and size, the error norm the
/// controller judged, the verdict, and the accepted steps after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialRow {
    pub trial: u64,
    pub t: f64,
    pub dt: f64,
    pub error: f64,
    pub accepted: bool,
    pub step: u64,
}

/// Stage nodes c_q of classical RK4.
const RK4_C: [f64; 4] = [0.0, 0.5, 0.5, 1.0];

/// Rounds per step of a fixed-step method.
pub fn rounds_per_step(method: Integrator) -> u64 {
    match method {
        Integrator::Euler => 1,
        Integrator::Rk4 => 4,
        Integrator::Dopri5 => 7,
    }
}

/// Where round `r` of a fixed-step run sits: step, stage and the time of its positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundPos {
    pub step: u64,
    pub stage: u32,
    pub t: f64,
}

pub fn fixed_round_pos(method: Integrator, dt: f64, round: u64) -> RoundPos {
    let per = rounds_per_step(method);
    let step = round / per;
    let stage = (round % per) as u32;
    let c = match method {
        Integrator::Rk4 => RK4_C[stage as usize],
        _ => 0.0,
    };
    RoundPos {
        step,
        stage,
        t: step_time(step, dt) + c * dt,
    }
}

/// Time of step `s`, computed from the step number so that it never drifts.
pub fn step_time(step: u64, dt: f64) -> f64 {
    step as f64 * dt
}

/// Euler or RK4 integration state of one swarm.
#[derive(Debug, Clone)]
pub struct FixedStepper {
    method: Integrator,
    dt: f64,
    /// Positions at the start of the current step.
    x0: SwarmPositions,
    /// k1, k2, k3 of the current RK4 step.
    k: [SwarmPositions; 3],
}

impl FixedStepper {
    /// `method` must be euler or rk4.
    pub fn new(method: Integrator, dt: f64, start: &SwarmPositions) -> Self {
        assert!(method != Integrator::Dopri5, "dopri5 has its own stepper");
        let n = start.len();
        FixedStepper {
            method,
            dt,
            x0: start.clone(),
            k: [
                SwarmPositions::zeros(n),
                SwarmPositions::zeros(n),
                SwarmPositions::zeros(n),
            ],
        }
    }

    pub fn rounds_per_step(&self) -> u64 {
        rounds_per_step(self.method)
    }

    /// Positions at the start of the current step.
    pub fn step_start(&self) -> &SwarmPositions {
        &self.x0
    }

    /// Rebuilds the state a stepper had at the start of `stage` of a step, from the step's
    /// start positions and the velocities of its earlier stages (what a rejoining agent finds
    /// in shared memory).
    pub fn restore(&mut self, x0: &SwarmPositions, earlier_stage_velocities: &[&SwarmPositions]) {
        self.x0.clone_from(x0);
        for (k, v) in self.k.iter_mut().zip(earlier_stage_velocities) {
            k.clone_from(v);
        }
    }

    /// One round: `v` is the swarm's velocity at the positions of `stage`; writes the positions
    /// of the next round into `next`. Returns true when this round completed a step.
    pub fn advance(&mut self, stage: u32, v: &SwarmPositions, next: &mut SwarmPositions) -> bool {
        let dt = self.dt;
        let n = v.len();
        next.xs.resize(n, 0.0);
        next.ys.resize(n, 0.0);
        match (self.method, stage) {
            (Integrator::Euler, _) => {
                axpy(&self.x0, dt, v, next);
                self.x0.clone_from(next);
                true
            }
            (Integrator::Rk4, 0..=2) => {
                let s = stage as usize;
                self.k[s].clone_from(v);
                let h = if stage == 2 { dt } else { 0.5 * dt };
                axpy(&self.x0, h, v, next);
                false
            }
            (Integrator::Rk4, _) => {
                let dt6 = dt / 6.0;
                let [k1, k2, k3] = &self.k;
                for (c, (x0, out)) in [(&self.x0.xs, &mut next.xs), (&self.x0.ys, &mut next.ys)]
                    .into_iter()
                    .enumerate()
                {
                    let (k1, k2, k3, k4) = if c == 0 {
                        (&k1.xs, &k2.xs, &k3.xs, &v.xs)
                    } else {
                        (&k1.ys, &k2.ys, &k3.ys, &v.ys)
                    };
                    for i in 0..n {
                        out[i] = x0[i] + dt6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                    }
                }
                self.x0.clone_from(next);
                true
            }
            (Integrator::Dopri5, _) => unreachable!("checked in new"),
        }
    }
}

/// out = x + h·v, coordinate-wise.
fn axpy(x: &SwarmPositions, h: f64, v: &SwarmPositions, out: &mut SwarmPositions) {
    for (o, (a, b)) in out.xs.iter_mut().zip(x.xs.iter().zip(&v.xs)) {
        *o = a + h * b;
    }
    for (o, (a, b)) in out.ys.iter_mut().zip(x.ys.iter().zip(&v.ys)) {
        *o = a + h * b;
    }
}

/// Dormand–Prince 5(4) tableau.
pub mod dp5 {
    pub const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
    pub const A: [[f64; 6]; 7] = [
        [0.0; 6],
        [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
        [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
        [
            19372.0 / 6561.0,
            -25360.0 / 2187.0,
            64448.0 / 6561.0,
            -212.0 / 729.0,
            0.0,
            0.0,
        ],
        [
            9017.0 / 3168.0,
            -355.0 / 33.0,
            46732.0 / 5247.0,
            49.0 / 176.0,
            -5103.0 / 18656.0,
            0.0,
        ],
        [
            35.0 / 384.0,
            0.0,
            500.0 / 1113.0,
            125.0 / 192.0,
            -2187.0 / 6784.0,
            11.0 / 84.0,
        ],
    ];
    /// b5 − b4: the embedded error estimate weights (7 stages, FSAL).
    pub const E: [f64; 7] = [
        71.0 / 57600.0,
        0.0,
        -71.0 / 16695.0,
        71.0 / 1920.0,
        -17253.0 / 339200.0,
        22.0 / 525.0,
        -1.0 / 40.0,
    ];
}

/// Dormand–Prince 5(4) state of one swarm. Stage q (0..=6) evaluates at the positions written
/// by stage q − 1; stage 6 evaluates at the candidate end point (FSAL: its velocity is k1 of
/// the next step when the step is accepted).
#[derive(Debug, Clone)]
pub struct Dopri5Stepper {
    x0: SwarmPositions,
    k: [SwarmPositions; 7],
    /// Candidate end positions of the current step.
    x_new: SwarmPositions,
}

impl Dopri5Stepper {
    pub fn new(start: &SwarmPositions) -> Self {
        let n = start.len();
        Dopri5Stepper {
            x0: start.clone(),
            k: std::array::from_fn(|_| SwarmPositions::zeros(n)),
            x_new: SwarmPositions::zeros(n),
        }
    }

    pub fn step_start(&self) -> &SwarmPositions {
        &self.x0
    }

    /// Stage `stage` received velocity `v`; writes the positions stage + 1 evaluates at.
    /// For stage 5 those are the candidate end point; stage 6 writes nothing.
    pub fn advance(&mut self, stage: u32, v: &SwarmPositions, dt: f64, next: &mut SwarmPositions) {
        let q = stage as usize;
        self.k[q].clone_from(v);
        if q == 6 {
            return;
        }
        let a = &dp5::A[q + 1];
        let n = v.len();
        next.xs.resize(n, 0.0);
        next.ys.resize(n, 0.0);
        for (x0, out, pick) in [
            (&self.x0.xs, &mut next.xs, 0usize),
            (&self.x0.ys, &mut next.ys, 1usize),
        ] {
            for i in 0..n {
                let mut acc = 0.0;
                for (j, aj) in a.iter().enumerate().take(q + 1) {
                    let kj = if pick == 0 {
                        self.k[j].xs[i]
                    } else {
                        self.k[j].ys[i]
                    };
                    acc += aj * kj;
                }
                out[i] = x0[i] + dt * acc;
            }
        }
        if q == 5 {
            self.x_new.clone_from(next);
        }
    }

    /// max_i |err_i| / (atol + rtol·max(|x0_i|, |x_new_i|)) over both coordinates of every
    /// individual, after stage 6 (NaN if any estimate is NaN). The max norm asks every
    /// coordinate to meet its tolerance (stricter than an RMS norm), and combining swarms by
    /// max is exact in any order.
    pub fn scaled_error(&self, dt: f64, rtol: f64, atol: f64) -> f64 {
        let mut worst = 0.0;
        for c in 0..2 {
            let (x0, x1) = if c == 0 {
                (&self.x0.xs, &self.x_new.xs)
            } else {
                (&self.x0.ys, &self.x_new.ys)
            };
            for i in 0..x0.len() {
                let mut e = 0.0;
                for (j, ej) in dp5::E.iter().enumerate() {
                    let kj = if c == 0 {
                        self.k[j].xs[i]
                    } else {
                        self.k[j].ys[i]
                    };
                    e += ej * kj;
                }
                let err = dt * e;
                let scale = atol + rtol * x0[i].abs().max(x1[i].abs());
                worst = max_or_nan(worst, (err / scale).abs());
            }
        }
        worst
    }

    /// Accept the step: the end point becomes the start and k7 becomes k1 (FSAL).
    pub fn accept(&mut self) {
        self.x0.clone_from(&self.x_new);
        self.k.swap(0, 6);
    }

    /// Rebuilds the state a stepper had after `stages` evaluations of a trial: its start
    /// positions `x0`, the stage velocities `k` (k1 first, as published since the trial began)
    /// and, once stage 5 has run, the candidate end point.
    pub fn restore(
        &mut self,
        x0: &SwarmPositions,
        k: &[&SwarmPositions],
        end: Option<&SwarmPositions>,
    ) {
        self.x0.clone_from(x0);
        for (mine, v) in self.k.iter_mut().zip(k) {
            mine.clone_from(v);
        }
        if let Some(end) = end {
            self.x_new.clone_from(end);
        }
    }

    /// Velocity at the start of the current step (k1), valid after the first stage 0 and after
    /// every accept.
    pub fn k1(&self) -> &SwarmPositions {
        &self.k[0]
    }

    /// Positions stage 1 evaluates at, from k1 alone: used to restart a step after a reject
    /// or an accept without evaluating stage 0 again.
    pub fn first_stage_positions(&self, dt: f64, next: &mut SwarmPositions) {
        let a = dp5::A[1][0];
        next.xs.clear();
        next.xs.extend(
            self.x0
                .xs
                .iter()
                .zip(&self.k[0].xs)
                .map(|(x, k)| x + dt * (a * k)),
        );
        next.ys.clear();
        next.ys.extend(
            self.x0
                .ys
                .iter()
                .zip(&self.k[0].ys)
                .map(|(y, k)| y + dt * (a * k)),
        );
    }
}

/// The step-size controller of Hairer's DOPRI5 (PI control, β = 0.04). Every process that
/// feeds it the same error norms takes the same decisions.
#[derive(Debug, Clone)]
pub struct StepControl {
    pub rtol: f64,
    pub atol: f64,
    fac_old: f64,
    rejected_last: bool,
}

/// Decision on a trial step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepDecision {
    pub accept: bool,
    /// Size of the next trial step.
    pub next_dt: f64,
}

const SAFETY: f64 = 0.9;
const FAC_MIN: f64 = 0.2;
const FAC_MAX: f64 = 10.0;
const BETA: f64 = 0.04;

impl StepControl {
    pub fn new(rtol: f64, atol: f64) -> Self {
        StepControl {
            rtol,
            atol,
            fac_old: 1e-4,
            rejected_last: false,
        }
    }

    /// `err` is the [`error_norm`] of the trial; `in_domain` is false when a
    /// stage or the end point left the domain of L, which always rejects.
    pub fn decide(&mut self, err: f64, dt: f64, in_domain: bool) -> StepDecision {
        if !in_domain || !err.is_finite() {
            self.rejected_last = true;
            return StepDecision {
                accept: false,
                next_dt: dt * 0.25,
            };
        }
        let expo1 = 0.2 - BETA * 0.75;
        let fac11 = err.powf(expo1);
        if err <= 1.0 {
            let fac = fac11 / self.fac_old.powf(BETA);
            let mut fac = (fac / SAFETY).clamp(1.0 / FAC_MAX, 1.0 / FAC_MIN);
            if self.rejected_last {
                fac = fac.max(1.0);
            }
            self.fac_old = err.max(1e-4);
            self.rejected_last = false;
            StepDecision {
                accept: true,
                next_dt: dt / fac,
            }
        } else {
            self.rejected_last = true;
            StepDecision {
                accept: false,
                next_dt: dt / (fac11 / SAFETY).min(1.0 / FAC_MIN),
            }
        }
    }
}

/// Combines the swarms' scaled errors into the norm the controller takes: their maximum,
/// NaN if any is NaN.
pub fn error_norm(per_swarm: impl IntoIterator<Item = f64>) -> f64 {
    per_swarm.into_iter().fold(0.0, max_or_nan)
}

fn max_or_nan(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// What one swarm contributes to a trial step's error norm: its scaled error, or +∞ when one
/// of its stage (or end) positions left the domain of L. Agents publish this one number in
/// their headers, and every process combines them with [`error_norm`]: a step that left D
/// anywhere gets a non-finite norm, which [`StepControl::decide`] rejects, exactly as if
/// `in_domain` were false.
pub fn swarm_trial_error(scaled_error: f64, stayed_in_domain: bool) -> f64 {
    if stayed_in_domain {
        scaled_error
    } else {
        f64::INFINITY
    }
}

/// Whether positions whose smallest collision sets are these lie in the domain D of L, where
/// every Q, W and O is positive: the rule by which a dopri5 trial step that left D is rejected.
pub fn in_domain(min_q: f64, min_w: f64, min_o: f64) -> bool {
    min_q > 0.0 && min_w > 0.0 && min_o > 0.0
}

/// One swarm's side of a dopri5 trial step, as the reference and the agents follow it:
/// whether every stage it evaluated stayed in D, and at the end its contribution to the step's
/// error norm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SwarmTrial {
    in_domain: bool,
}

impl Default for SwarmTrial {
    fn default() -> Self {
        SwarmTrial { in_domain: true }
    }
}

impl SwarmTrial {
    /// Takes in the evaluation of one stage at this swarm's positions.
    pub fn observe(&mut self, e: &SwarmEval) {
        self.in_domain &= in_domain(e.min_q, e.min_w, e.min_o);
    }

    /// This swarm's contribution to the error norm of the trial of size `h` that `stepper`
    /// has just completed (see [`swarm_trial_error`]).
    pub fn error(&self, stepper: &Dopri5Stepper, h: f64, rtol: f64, atol: f64) -> f64 {
        swarm_trial_error(stepper.scaled_error(h, rtol, atol), self.in_domain)
    }
}

/// What follows a trial step's end (see [`AdaptiveClock::turn`]).
#[derive(Debug, Clone, PartialEq)]
pub enum NextTrial {
    /// The next trial step has begun, with this size.
    Begun(f64),
    /// The step just accepted reached t_end.
    Finished,
    /// The step size underflowed: the run ends, for this reason.
    Underflow(String),
}

/// The end of one trial step and what follows it.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialTurn {
    pub end: TrialEnd,
    /// The trial as `trials.csv` records it.
    pub row: TrialRow,
    pub next: NextTrial,
}

/// Outcome of a trial step for whoever follows the adaptive clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrialEnd {
    /// Accepted: the step's number and its end time.
    Accepted {
        step: u64,
        t: f64,
    },
    Rejected,
}

/// An [`AdaptiveClock`] in the middle of a trial step, field by field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockCheckpoint {
    /// Start of the trial, its size, whether it ends the run, the proposed size.
    pub t: f64,
    pub h: f64,
    pub last: bool,
    pub dt: f64,
    pub fac_old: f64,
    pub rejected_last: bool,
    pub step: u64,
    pub accepted: u64,
    pub rejected: u64,
}

/// Time and step size of a dopri5 run: where the next trial step starts, how long it is, and
/// what the controller decides at its end. The reference, every agent and the monitor each
/// run their own copy on the same error norms, so they agree on every decision without
/// asking anyone.
#[derive(Debug, Clone)]
pub struct AdaptiveClock {
    control: StepControl,
    t_end: f64,
    dt_min: f64,
    /// Start of the current (or next) trial step.
    t: f64,
    /// Proposed size of the next trial step.
    dt: f64,
    /// Current trial: its size, and whether it ends the run.
    trial: Option<(f64, bool)>,
    pub step: u64,
    pub accepted: u64,
    pub rejected: u64,
}

impl AdaptiveClock {
    pub fn new(dt: f64, t_end: f64, rtol: f64, atol: f64) -> Self {
        AdaptiveClock {
            control: StepControl::new(rtol, atol),
            t_end,
            dt_min: 1e-12 * t_end.max(1.0),
            t: 0.0,
            dt,
            trial: None,
            step: 0,
            accepted: 0,
            rejected: 0,
        }
    }

    /// Time of the last accepted step.
    pub fn t(&self) -> f64 {
        self.t
    }

    pub fn finished(&self) -> bool {
        self.t >= self.t_end
    }

    /// Starts a trial step and returns its size; the last one is cut to end exactly at t_end.
    /// Fails with a message when the step size has underflowed.
    pub fn begin_trial(&mut self) -> Result<f64, String> {
        let last = self.t + self.dt >= self.t_end;
        let h = if last { self.t_end - self.t } else { self.dt };
        if h < self.dt_min {
            return Err(format!(
                "step size underflow at t = {} (dt = {h:e})",
                self.t
            ));
        }
        self.trial = Some((h, last));
        Ok(h)
    }

    /// The clock's whole state while a trial is in progress (after [`AdaptiveClock::begin_trial`]),
    /// for a process that must take over its decisions.
    pub fn checkpoint(&self) -> Option<ClockCheckpoint> {
        let (h, last) = self.trial?;
        Some(ClockCheckpoint {
            t: self.t,
            dt: self.dt,
            h,
            last,
            fac_old: self.control.fac_old,
            rejected_last: self.control.rejected_last,
            step: self.step,
            accepted: self.accepted,
            rejected: self.rejected,
        })
    }

    /// Puts the clock where [`AdaptiveClock::checkpoint`] found it.
    pub fn restore(&mut self, c: &ClockCheckpoint) {
        self.t = c.t;
        self.dt = c.dt;
        self.trial = Some((c.h, c.last));
        self.control.fac_old = c.fac_old;
        self.control.rejected_last = c.rejected_last;
        self.step = c.step;
        self.accepted = c.accepted;
        self.rejected = c.rejected;
    }

    /// Size of the current trial step.
    pub fn trial_dt(&self) -> Option<f64> {
        self.trial.map(|(h, _)| h)
    }

    /// Trials ended so far: the index of the current one.
    pub fn trials(&self) -> u64 {
        self.accepted + self.rejected
    }

    /// The one rule at the end of every trial step, the same in the reference, every agent
    /// and the monitor: end the trial with every swarm's contribution (see
    /// [`swarm_trial_error`]), then begin the next one unless the run reached t_end.
    pub fn turn(&mut self, swarm_errors: impl IntoIterator<Item = f64>) -> TrialTurn {
        let (end, row) = self.end_trial_logged(swarm_errors);
        let next = if self.finished() {
            NextTrial::Finished
        } else {
            match self.begin_trial() {
                Ok(h) => NextTrial::Begun(h),
                Err(why) => NextTrial::Underflow(why),
            }
        };
        TrialTurn { end, row, next }
    }

    /// Ends the current trial like [`AdaptiveClock::end_trial`] and returns it as a row of
    /// `trials.csv`, with the outcome.
    pub fn end_trial_logged(
        &mut self,
        swarm_errors: impl IntoIterator<Item = f64>,
    ) -> (TrialEnd, TrialRow) {
        let (trial, t) = (self.trials(), self.t);
        let dt = self.trial_dt().expect("a trial step in progress");
        let error = error_norm(swarm_errors);
        let end = self.end_trial_norm(error);
        let row = TrialRow {
            trial,
            t,
            dt,
            error,
            accepted: matches!(end, TrialEnd::Accepted { .. }),
            step: self.step,
        };
        (end, row)
    }

    /// Ends the current trial with the contributions of every swarm (see
    /// [`swarm_trial_error`]).
    pub fn end_trial(&mut self, swarm_errors: impl IntoIterator<Item = f64>) -> TrialEnd {
        self.end_trial_norm(error_norm(swarm_errors))
    }

    /// [`AdaptiveClock::end_trial`] with the swarms' contributions already combined by
    /// [`error_norm`] (as `trials.csv` records them).
    pub fn end_trial_norm(&mut self, err: f64) -> TrialEnd {
        let (h, last) = self.trial.take().expect("a trial step in progress");
        let decision = self.control.decide(err, h, true);
        self.dt = decision.next_dt;
        if decision.accept {
            self.accepted += 1;
            self.step += 1;
            self.t = if last { self.t_end } else { self.t + h };
            TrialEnd::Accepted {
                step: self.step,
                t: self.t,
            }
        } else {
            self.rejected += 1;
            TrialEnd::Rejected
        }
    }
}
