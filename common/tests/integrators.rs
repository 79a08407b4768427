//! The integrators of `lbcs::integrate` driven round by round exactly as `lbcs-world reference`
//! drives them (one stepper per swarm, one `Model::evaluate` per round), on the paper scenario
//! of DESIGN §2 and on a stiff start:
//!
//! * rk4 at dt = 0.05 to t = 800: L never increases from one step to the next, Q > 0 and W > 0
//!   at every round, both centroids arrive;
//! * convergence order: halving dt divides the end-point error by ≈ 2 (euler) and ≈ 16 (rk4);
//! * dopri5 at rtol = atol = 1e-10 agrees with rk4 at dt = 0.002 at t = 800, and tightened
//!   (1e-12 against dt = 0.00125) the two agree to a few 1e-9 at t = 200;
//! * dopri5 from a stiff start rejects steps and never accepts one that leaves the domain, at
//!   a tolerance where the error control alone would.

use lbcs::integrate::{self, Dopri5Stepper, FixedStepper, Integrator, StepControl};
use lbcs::model::{Evaluation, Model, SwarmPositions};
use lbcs::scenario::{self, Overrides, PAPER_TOML, Resolved, Source};

fn paper(t_end: Option<f64>) -> Resolved {
    let o = Overrides {
        t_end,
        ..Overrides::default()
    };
    scenario::parse(PAPER_TOML, Source::Embedded, &o).expect("the paper scenario is valid")
}

fn in_domain(e: &Evaluation) -> bool {
    e.min_q > 0.0 && e.min_w > 0.0 && e.min_o > 0.0
}

/// Integrates with euler or rk4 for `steps` steps, as `reference` does. `on_round` sees every
/// evaluation (every stage of every step) with its step and stage; returns the end positions.
fn fixed(
    model: &Model,
    start: &[SwarmPositions],
    method: Integrator,
    dt: f64,
    steps: u64,
    mut on_round: impl FnMut(u64, u32, &[SwarmPositions], &Evaluation),
) -> Vec<SwarmPositions> {
    let mut steppers: Vec<FixedStepper> = start
        .iter()
        .map(|p| FixedStepper::new(method, dt, p))
        .collect();
    let mut positions = start.to_vec();
    let mut next = positions.clone();
    for round in 0.. {
        let at = integrate::fixed_round_pos(method, dt, round);
        let eval = model.evaluate(&positions);
        on_round(at.step, at.stage, &positions, &eval);
        if at.stage == 0 && at.step == steps {
            break;
        }
        for ((st, v), nx) in steppers
            .iter_mut()
            .zip(&eval.velocities)
            .zip(next.iter_mut())
        {
            st.advance(at.stage, v, nx);
        }
        std::mem::swap(&mut positions, &mut next);
    }
    positions
}

#[derive(Debug, Default)]
struct AdaptiveRun {
    end: Vec<SwarmPositions>,
    accepted: u64,
    rejected: u64,
    /// Rejections because a stage or the end point left D.
    rejected_out_of_domain: u64,
    /// Smallest min(Q, W, O) over every stage of every accepted step.
    min_gap_accepted: f64,
    /// L at every accepted step (index 0: the start).
    lyapunov: Vec<f64>,
    min_dt: f64,
    max_dt: f64,
}

/// Integrates with dopri5 to `t_end`, as `reference` does (FSAL, the shared step controller,
/// a step leaving D is rejected).
fn dopri5(
    model: &Model,
    start: &[SwarmPositions],
    dt0: f64,
    t_end: f64,
    rtol: f64,
    atol: f64,
) -> AdaptiveRun {
    let mut control = StepControl::new(rtol, atol);
    let mut steppers: Vec<Dopri5Stepper> = start.iter().map(Dopri5Stepper::new).collect();
    let mut stage_pos = start.to_vec();
    let mut next = start.to_vec();
    let eval0 = model.evaluate(&stage_pos);
    assert!(in_domain(&eval0), "start outside D");
    let mut run = AdaptiveRun {
        min_gap_accepted: eval0.min_q.min(eval0.min_w).min(eval0.min_o),
        lyapunov: vec![eval0.lyapunov],
        min_dt: f64::INFINITY,
        ..AdaptiveRun::default()
    };
    for (st, (v, nx)) in steppers
        .iter_mut()
        .zip(eval0.velocities.iter().zip(&mut next))
    {
        st.advance(0, v, 0.0, nx);
    }
    let mut t = 0.0f64;
    let mut dt = dt0;
    while t < t_end {
        let last = t + dt >= t_end;
        let h = if last { t_end - t } else { dt };
        assert!(h > 1e-12 * t_end, "step size underflow at t = {t}");
        for (st, sp) in steppers.iter().zip(stage_pos.iter_mut()) {
            st.first_stage_positions(h, sp);
        }
        let mut ok = true;
        let mut gap = f64::INFINITY;
        let mut end_l = f64::NAN;
        for stage in 1..=6u32 {
            let eval = model.evaluate(&stage_pos);
            ok &= in_domain(&eval);
            gap = gap.min(eval.min_q).min(eval.min_w).min(eval.min_o);
            for (st, (v, nx)) in steppers
                .iter_mut()
                .zip(eval.velocities.iter().zip(&mut next))
            {
                st.advance(stage, v, h, nx);
            }
            if stage < 6 {
                std::mem::swap(&mut stage_pos, &mut next);
            } else {
                end_l = eval.lyapunov;
            }
        }
        let err = integrate::error_norm(steppers.iter().map(|st| st.scaled_error(h, rtol, atol)));
        let decision = control.decide(err, h, ok);
        if decision.accept {
            run.accepted += 1;
            t = if last { t_end } else { t + h };
            for st in &mut steppers {
                st.accept();
            }
            run.min_gap_accepted = run.min_gap_accepted.min(gap);
            run.lyapunov.push(end_l);
            run.min_dt = run.min_dt.min(h);
            run.max_dt = run.max_dt.max(h);
        } else {
            run.rejected += 1;
            run.rejected_out_of_domain += u64::from(!ok);
        }
        dt = decision.next_dt;
    }
    run.end = stage_pos;
    run
}

fn max_abs_diff(a: &[SwarmPositions], b: &[SwarmPositions]) -> f64 {
    a.iter()
        .zip(b)
        .flat_map(|(p, q)| p.xs.iter().zip(&q.xs).chain(p.ys.iter().zip(&q.ys)))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn end_state(r: &Resolved, method: Integrator, dt: f64, t_end: f64) -> Vec<SwarmPositions> {
    let steps = (t_end / dt).round() as u64;
    assert!(
        (steps as f64 * dt - t_end).abs() < 1e-9,
        "dt must divide t_end"
    );
    fixed(&r.model, &r.start, method, dt, steps, |_, _, _, _| {})
}

#[test]
fn rk4_on_the_paper_scenario_descends_stays_in_the_domain_and_arrives() {
    let r = paper(None);
    let dt = 0.05;
    let steps = r.fixed_steps();
    assert_eq!(steps, 16_000);
    let mut prev_l = f64::INFINITY;
    let mut checked_steps = 0u64;
    let mut rounds = 0u64;
    let mut last = None;
    let end = fixed(
        &r.model,
        &r.start,
        Integrator::Rk4,
        dt,
        steps,
        |step, stage, _, e| {
            rounds += 1;
            // Q > 0 and W > 0 at every round: the stage positions are inside D too.
            assert!(
                e.min_q > 0.0 && e.min_w > 0.0,
                "step {step} stage {stage}: min Q {:e}, min W {:e}",
                e.min_q,
                e.min_w
            );
            assert!(
                e.lyapunov.is_finite(),
                "step {step} stage {stage}: L = {}",
                e.lyapunov
            );
            if stage == 0 {
                assert!(
                    e.lyapunov <= prev_l,
                    "L increased from step {} to step {step}: {prev_l:e} → {:e}",
                    step.wrapping_sub(1),
                    e.lyapunov
                );
                prev_l = e.lyapunov;
                checked_steps += 1;
                last = Some(e.clone());
            }
        },
    );
    assert_eq!(checked_steps, steps + 1);
    assert_eq!(rounds, 4 * steps + 1);
    let last = last.expect("steps ran");
    for (k, sw) in last.swarms.iter().enumerate() {
        let d = (sw.centroid - r.model.swarms[k].target).norm();
        assert!(
            r.model.arrived(k, sw.centroid) && d <= r.model.swarms[k].target_radius,
            "swarm {k}: centroid {d} from its target at t = 800"
        );
        eprintln!("swarm {k}: centroid {d:.4} from its target at t = 800");
    }
    eprintln!("L: {:e} at t = 800", last.lyapunov);
    assert!(max_abs_diff(&end, &r.start) > 1.0, "nothing moved");
}

#[test]
fn convergence_order_of_euler_and_rk4() {
    let t_end = 20.0;
    let r = paper(Some(t_end));
    // Reference: dopri5 at a tolerance far below every error measured here (independent of
    // the fixed-step code).
    let exact = dopri5(&r.model, &r.start, 0.01, t_end, 1e-13, 1e-13);
    let err = |method, dt| max_abs_diff(&end_state(&r, method, dt, t_end), &exact.end);

    // Two successive halvings each, in the asymptotic range (euler is stable to dt ≈ 0.7
    // here, rk4's error at dt = 0.1 is already ~1e-4).
    for (method, dts, band) in [
        (Integrator::Euler, [0.01, 0.005, 0.0025], 1.8..=2.2),
        (Integrator::Rk4, [0.1, 0.05, 0.025], 14.0..=18.0),
    ] {
        let errors: Vec<f64> = dts.iter().map(|&dt| err(method, dt)).collect();
        for w in 0..2 {
            let ratio = errors[w] / errors[w + 1];
            eprintln!(
                "{}: error {:e} at dt {}, {:e} at dt {}: ratio {ratio:.4}",
                method.name(),
                errors[w],
                dts[w],
                errors[w + 1],
                dts[w + 1]
            );
            assert!(
                band.contains(&ratio),
                "{}: halving dt from {} divided the end-point error by {ratio} (errors {:e}, {:e}), expected {band:?}",
                method.name(),
                dts[w],
                errors[w],
                errors[w + 1]
            );
        }
    }
    let r2 = err(Integrator::Rk4, 0.025);
    // The reference must be far more accurate than the finest error it judges.
    let fine = end_state(&r, Integrator::Rk4, 0.0025, t_end);
    let ref_err = max_abs_diff(&fine, &exact.end);
    eprintln!("rk4 at dt 0.0025 vs the dopri5 reference: {ref_err:e}");
    assert!(
        ref_err < 1e-2 * r2,
        "reference not accurate enough: {ref_err:e} vs {r2:e}"
    );
}

#[test]
fn dopri5_agrees_with_fine_rk4_on_the_paper_scenario() {
    let r = paper(None);
    let t_end = r.scenario.time.t_end;
    assert_eq!(t_end, 800.0);
    let adaptive = dopri5(&r.model, &r.start, r.scenario.time.dt, t_end, 1e-10, 1e-10);
    let rk4 = end_state(&r, Integrator::Rk4, 0.002, t_end);
    let diff = max_abs_diff(&adaptive.end, &rk4);
    eprintln!(
        "dopri5 (rtol = atol = 1e-10): {} accepted, {} rejected steps, dt {:e}..{:e}; \
         max |x_dopri5 − x_rk4(dt 0.002)| at t = 800: {diff:e}",
        adaptive.accepted, adaptive.rejected, adaptive.min_dt, adaptive.max_dt
    );
    assert!(diff <= 1e-7, "dopri5 and rk4 differ by {diff:e} at t = 800");
    assert!(adaptive.min_gap_accepted > 0.0);
    // Sanity: both really went somewhere (the end state is at the targets, not the start).
    assert!(max_abs_diff(&rk4, &r.start) > 10.0);
}

#[test]
fn dopri5_and_rk4_converge_to_the_same_solution() {
    // The 1e-7 agreement above is between two solutions that are each ~2e-7 from the converged
    // one at t = 800 (rk4 at dt = 0.005 and dopri5 at 1e-10, measured against rk4 at 0.0025
    // and dopri5 at 1e-13), so it holds partly by cancellation. Tightened on both sides the
    // two integrators agree to a few 1e-9: checked on the first 200 time units (the swarms
    // cross near t ≈ 110–150 and the rk4 error peaks near t ≈ 195).
    let t_end = 200.0;
    let r = paper(Some(t_end));
    let adaptive = dopri5(&r.model, &r.start, r.scenario.time.dt, t_end, 1e-12, 1e-12);
    let rk4 = end_state(&r, Integrator::Rk4, 0.00125, t_end);
    let diff = max_abs_diff(&adaptive.end, &rk4);
    eprintln!(
        "dopri5 (1e-12, {} steps) vs rk4 (dt 0.00125) at t = {t_end}: {diff:e}",
        adaptive.accepted
    );
    assert!(
        diff <= 1e-8,
        "dopri5 and rk4 differ by {diff:e} at t = {t_end}"
    );
}

/// Two swarms of four packed at Q = W = O = 0.05 (gap between disk edges ≈ 0.05 and ≈ 0.035
/// to the obstacle), far from their targets, with a first trial step of 1.0.
const STIFF: &str = r#"
name = "stiff"
[time]
t_end = 50.0
dt = 1.0
integrator = "dopri5"
rtol = TOL
atol = TOL

[[swarm]]
name = "red"
count = 4
radius = 0.5
target = { center = [50.0, 50.0], radius = 0.5 }
start = { positions = [[0.0, 0.0], [1.0488088481701516, 0.0], [0.0, 1.0488088481701516], [1.0488088481701516, 1.0488088481701516]] }
gains = { alpha = 50.0, beta = 10.0, gamma = 0.1, lambda = 10.0, eta = 10.0, mu = 0.001, phi = 0.001 }

[[swarm]]
name = "blue"
count = 4
radius = 0.5
target = { center = [-50.0, 50.0], radius = 0.5 }
start = { positions = [[-1.0488088481701516, 0.0], [-2.097617696340303, 0.0], [-1.0488088481701516, 1.0488088481701516], [-2.097617696340303, 1.0488088481701516]] }
gains = { alpha = 50.0, beta = 10.0, gamma = 0.1, lambda = 10.0, eta = 10.0, mu = 0.001, phi = 0.001 }

[[obstacle]]
center = [0.5244044240850758, 2.38484776975889]
radius = 0.9
"#;

#[test]
fn dopri5_from_a_stiff_start_rejects_steps_and_stays_in_the_domain() {
    // At 1e-6 the error control alone keeps every accepted step in D; at 1e-2 it would accept
    // a step that jumps into a contact, and only the controller's domain check rejects it.
    for tol in [1e-6, 1e-2] {
        let text = STIFF.replace("TOL", &format!("{tol:e}"));
        let r = scenario::parse(&text, Source::File("STIFF".into()), &Overrides::default())
            .expect("valid");
        let e0 = r.model.evaluate(&r.start);
        assert!(
            [e0.min_q, e0.min_w, e0.min_o]
                .iter()
                .all(|v| (0.04..=0.06).contains(v)),
            "stiff start: min Q {}, min W {}, min O {}",
            e0.min_q,
            e0.min_w,
            e0.min_o
        );
        let t = &r.scenario.time;
        assert_eq!((t.rtol, t.atol, t.dt), (tol, tol, 1.0));
        let run = dopri5(&r.model, &r.start, t.dt, t.t_end, t.rtol, t.atol);
        eprintln!(
            "stiff dopri5 at rtol = atol = {tol:e}: {} accepted, {} rejected ({} for leaving D), \
             dt {:e}..{:e}, smallest Q/W/O over every stage of every accepted step {:e}",
            run.accepted,
            run.rejected,
            run.rejected_out_of_domain,
            run.min_dt,
            run.max_dt,
            run.min_gap_accepted
        );
        assert!(
            run.rejected > 0,
            "tol {tol:e}: a stiff start must reject steps"
        );
        assert!(
            run.min_gap_accepted > 0.0,
            "tol {tol:e}: an accepted step left the domain: min Q/W/O {:e}",
            run.min_gap_accepted
        );
        let end = r.model.evaluate(&run.end);
        assert!(in_domain(&end), "tol {tol:e}: end state outside D");
        assert!(
            end.lyapunov < e0.lyapunov,
            "tol {tol:e}: L did not fall: {:e} → {:e}",
            e0.lyapunov,
            end.lyapunov
        );
    }
}

#[test]
fn an_adaptive_clock_restored_from_a_checkpoint_decides_as_the_original() {
    // A pseudo-random error sequence with rejections, acceptances and a domain exit.
    let errors = [
        3.0,
        0.5,
        f64::INFINITY,
        0.9,
        0.01,
        2.5,
        1.5,
        0.2,
        f64::NAN,
        0.7,
        0.3,
    ];
    let mut original = integrate::AdaptiveClock::new(0.5, 10.0, 1e-6, 1e-6);
    for cut in 0..errors.len() {
        let mut clock = original.clone();
        // Run the original up to the cut, then hand its checkpoint to a fresh clock.
        for &e in &errors[..cut] {
            clock.begin_trial().unwrap();
            clock.end_trial_norm(e);
        }
        clock.begin_trial().unwrap();
        let checkpoint = clock.checkpoint().expect("a trial in progress");
        let mut successor = integrate::AdaptiveClock::new(9.0, 10.0, 1e-6, 1e-6);
        successor.restore(&checkpoint);
        for &e in &errors[cut..] {
            let (a, b) = (clock.end_trial_norm(e), successor.end_trial_norm(e));
            assert_eq!(a, b, "cut {cut}");
            assert_eq!(clock.checkpoint(), successor.checkpoint());
            match (clock.begin_trial(), successor.begin_trial()) {
                (Ok(h), Ok(g)) => assert_eq!(h.to_bits(), g.to_bits(), "cut {cut}"),
                (a, b) => assert_eq!(a, b),
            }
        }
        assert_eq!(
            (clock.accepted, clock.rejected),
            (successor.accepted, successor.rejected)
        );
    }
    original.begin_trial().unwrap();
    assert!(original.checkpoint().is_some());
}
