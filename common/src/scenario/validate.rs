//! Validation of a scenario, one named check per section, each returning the first
//! [`Problem`] it finds, in the order of the file.

use super::diagnostics::{Problem, Seg, nice, problem};
use super::schema::{
    ANY_SWARM, Coupling, GainsSpec, LinkSpec, LockstepSpec, MAX_SNAPSHOTS, MAX_WINDOW, MonitorSpec,
    ObstacleSpec, Scenario, SupervisionSpec, SwarmSpec, TimeSpec, default_snapshots, fault_target,
    fixed_steps,
};
use crate::fault::{FaultAction, FaultSpec};
use crate::integrate::{Integrator, rounds_per_step};
use Seg::{Index, Key};

/// A round step at most `dt` that divides `t_end` (1, 2, 2.5, 4 or 5 times a power of ten, if
/// one is within a factor 10 of `dt`), else t_end / ⌈t_end / dt⌉.
fn dividing_dt(t_end: f64, dt: f64) -> f64 {
    let decade = 10f64.powi(dt.log10().floor() as i32);
    for scale in [decade, decade / 10.0] {
        for m in [5.0, 4.0, 2.5, 2.0, 1.0] {
            let c = m * scale;
            let steps = (t_end / c).round();
            if c <= dt && steps >= 1.0 && (steps * c - t_end).abs() <= 1e-9 * t_end {
                return c;
            }
        }
    }
    t_end / (t_end / dt).ceil()
}

fn check_finite_pos(path: Vec<Seg>, v: f64, name: &str) -> Result<(), Problem> {
    if !v.is_finite() || v <= 0.0 {
        return Err(problem(
            path,
            format!("{name} must be a finite number > 0, got {v}"),
            format!("give {name} a positive value"),
        ));
    }
    Ok(())
}

fn check_point(path: Vec<Seg>, p: [f64; 2]) -> Result<(), Problem> {
    if !(p[0].is_finite() && p[1].is_finite()) {
        return Err(problem(
            path,
            format!("coordinates must be finite, got [{}, {}]", p[0], p[1]),
            "write both coordinates as finite numbers",
        ));
    }
    Ok(())
}

/// Checks every section in the order of the file; the first problem found is the one reported.
pub(super) fn validate(s: &Scenario) -> Result<(), Problem> {
    check_time(&s.time)?;
    check_coupling(&s.time)?;
    check_lockstep(&s.lockstep)?;
    check_swarms(&s.swarm)?;
    check_obstacles(&s.obstacle)?;
    check_links(s)?;
    check_monitor(&s.monitor, s.time.t_end)?;
    check_supervision(&s.supervision)?;
    check_waits_within_stall(s)?;
    check_faults(s)
}

fn check_time(t: &TimeSpec) -> Result<(), Problem> {
    check_finite_pos(vec![Key("time"), Key("t_end")], t.t_end, "t_end")?;
    check_finite_pos(vec![Key("time"), Key("dt")], t.dt, "dt")?;
    if t.dt > t.t_end {
        return Err(Problem {
            related: vec![vec![Key("time"), Key("t_end")]],
            ..problem(
                vec![Key("time"), Key("dt")],
                format!(
                    "dt = {} is larger than t_end = {}: the run would not have one whole step",
                    t.dt, t.t_end
                ),
                "make dt at most t_end (or t_end at least dt)",
            )
        });
    }
    if t.integrator == Integrator::Dopri5 {
        check_finite_pos(vec![Key("time"), Key("rtol")], t.rtol, "rtol")?;
        check_finite_pos(vec![Key("time"), Key("atol")], t.atol, "atol")
    } else {
        check_fixed_steps(t)
    }
}

/// A fixed-step run (euler, rk4) has a whole number of steps, and not too many to log.
fn check_fixed_steps(t: &TimeSpec) -> Result<(), Problem> {
    let steps = fixed_steps(t);
    if ((steps as f64) * t.dt - t.t_end).abs() > 1e-9 * t.t_end {
        let ratio = t.t_end / t.dt;
        let below = (ratio.floor().max(1.0)) * t.dt;
        let above = (ratio.floor().max(1.0) + 1.0) * t.dt;
        let dt_fit = dividing_dt(t.t_end, t.dt);
        return Err(Problem {
            related: vec![vec![Key("time"), Key("dt")]],
            ..problem(
                vec![Key("time"), Key("t_end")],
                format!(
                    "t_end = {} is not a whole number of steps of dt = {} (t_end / dt = {})",
                    t.t_end,
                    t.dt,
                    nice(ratio)
                ),
                format!(
                    "use t_end = {} or {}, or a dt that divides t_end (such as {})",
                    nice(below),
                    nice(above),
                    nice(dt_fit)
                ),
            )
        });
    }
    if steps > 1 << 40 {
        return Err(problem(
            vec![Key("time"), Key("dt")],
            format!("t_end / dt = {steps} steps is more than lbcs can log"),
            "use a larger dt",
        ));
    }
    Ok(())
}

/// `latest` holds its peers' states over a step's stages, which only a fixed step has; the
/// pacing rate is a finite factor.
fn check_coupling(t: &TimeSpec) -> Result<(), Problem> {
    if t.coupling == Coupling::Latest && t.integrator == Integrator::Dopri5 {
        return Err(Problem {
            related: vec![vec![Key("time"), Key("integrator")]],
            ..problem(
                vec![Key("time"), Key("coupling")],
                "coupling = \"latest\" cannot go with integrator = \"dopri5\": its trial steps need every swarm's error of the same trial",
                "use integrator = \"rk4\" or \"euler\" with latest, or coupling = \"lockstep\" with dopri5",
            )
        });
    }
    if !t.rate.is_finite() || t.rate < 0.0 {
        return Err(problem(
            vec![Key("time"), Key("rate")],
            format!("rate must be a finite number >= 0, got {}", t.rate),
            "use 1 for real time, 10 for ten times faster, or 0 (as fast as possible)",
        ));
    }
    Ok(())
}

/// Every `[[link]]` names swarms of the run (or `*`), and its delay, jitter and loss are
/// usable; loss only where a lost state cannot stall the run (`latest`).
fn check_links(s: &Scenario) -> Result<(), Problem> {
    for (i, l) in s.link.iter().enumerate() {
        for (key, name) in [("from", &l.from), ("to", &l.to)] {
            if name != ANY_SWARM && !s.swarm.iter().any(|w| &w.name == name) {
                let names: Vec<&str> = s.swarm.iter().map(|w| w.name.as_str()).collect();
                return Err(problem(
                    link_path(i, key),
                    format!("link {key} = `{name}` names no swarm of this run"),
                    format!("use one of {} or \"*\" (any swarm)", names.join(", ")),
                ));
            }
        }
        check_link_values(s.time.coupling, i, l)?;
    }
    Ok(())
}

fn check_link_values(coupling: Coupling, i: usize, l: &LinkSpec) -> Result<(), Problem> {
    for (key, v) in [("delay_ms", l.delay_ms), ("jitter_ms", l.jitter_ms)] {
        if !v.is_finite() || !(0.0..=3.6e6).contains(&v) {
            return Err(problem(
                link_path(i, key),
                format!("{key} must be between 0 and 3600000 (an hour), got {v}"),
                format!("give {key} in milliseconds, e.g. {key} = 5"),
            ));
        }
    }
    if !(0.0..1.0).contains(&l.loss) {
        return Err(problem(
            link_path(i, "loss"),
            format!("loss must be a probability in [0, 1), got {}", l.loss),
            "use e.g. loss = 0.01 for one state in a hundred lost",
        ));
    }
    if l.loss > 0.0 && coupling == Coupling::Lockstep {
        return Err(Problem {
            related: vec![vec![Key("time"), Key("coupling")]],
            ..problem(
                link_path(i, "loss"),
                format!(
                    "loss = {} in a lockstep run: every round waits for every state, so a lost one would stall it",
                    l.loss
                ),
                "set time.coupling = \"latest\" to study loss, or remove loss from this link",
            )
        });
    }
    Ok(())
}

/// A paced step and a link's delay are waits the world must not take for a stall.
fn check_waits_within_stall(s: &Scenario) -> Result<(), Problem> {
    let stall = s.supervision.stall_timeout_ms as f64;
    let stall_path = vec![Key("supervision"), Key("stall_timeout_ms")];
    if s.time.rate > 0.0 && s.time.dt / s.time.rate * 1e3 >= stall / 2.0 {
        return Err(Problem {
            related: vec![vec![Key("time"), Key("dt")], stall_path],
            ..problem(
                vec![Key("time"), Key("rate")],
                format!(
                    "at rate = {} a step of dt = {} takes {} ms of wall time, at least half of stall_timeout_ms = {}: the world would take the paced agents for stalled",
                    s.time.rate,
                    s.time.dt,
                    nice(s.time.dt / s.time.rate * 1e3),
                    s.supervision.stall_timeout_ms
                ),
                "raise supervision.stall_timeout_ms above twice dt / rate (in ms), or raise rate",
            )
        });
    }
    for (i, l) in s.link.iter().enumerate() {
        if l.delay_ms + l.jitter_ms >= stall / 2.0 {
            return Err(Problem {
                related: vec![stall_path],
                ..problem(
                    link_path(i, "delay_ms"),
                    format!(
                        "delay_ms + jitter_ms = {} is at least half of stall_timeout_ms = {}: the world would take agents waiting for the link for stalled",
                        nice(l.delay_ms + l.jitter_ms),
                        s.supervision.stall_timeout_ms
                    ),
                    "raise supervision.stall_timeout_ms above twice the link's delay and jitter",
                )
            });
        }
    }
    Ok(())
}

/// The path `link[i].key`.
fn link_path(i: usize, key: &'static str) -> Vec<Seg> {
    vec![Key("link"), Index(i), Key(key)]
}

fn check_lockstep(l: &LockstepSpec) -> Result<(), Problem> {
    if l.window == 0 || l.window > MAX_WINDOW {
        return Err(problem(
            vec![Key("lockstep"), Key("window")],
            format!(
                "window must be between 1 and {MAX_WINDOW}, got {}",
                l.window
            ),
            "use 1 for a strict barrier or a few dozen rounds for throughput",
        ));
    }
    Ok(())
}

/// The most swarms a run has room for: a doorbell per agent on the doorbell page, and the
/// event id 2 + k with which agent k announces itself across hosts must fit iceoryx2's 255.
pub const MAX_SWARMS: usize = 253;
const _: () = assert!(MAX_SWARMS <= crate::doorbell::MAX_AGENTS);

fn check_swarms(swarms: &[SwarmSpec]) -> Result<(), Problem> {
    if swarms.is_empty() {
        return Err(problem(
            vec![Key("swarm")],
            "there is no swarm",
            "add at least one [[swarm]] table (see `lbcs-world scenario`)",
        ));
    }
    if swarms.len() > MAX_SWARMS {
        return Err(problem(
            vec![Key("swarm")],
            format!("{} swarms, more than a run has room for", swarms.len()),
            format!("use at most {MAX_SWARMS} swarms (one agent each), or fewer, larger swarms"),
        ));
    }
    for (k, sw) in swarms.iter().enumerate() {
        check_swarm_name(swarms, k)?;
        check_swarm_count(k, sw)?;
        check_finite_pos(swarm_path(k, &["radius"]), sw.radius, "radius")?;
        check_point(swarm_path(k, &["target", "center"]), sw.target.center)?;
        check_finite_pos(
            swarm_path(k, &["target", "radius"]),
            sw.target.radius,
            "the target radius",
        )?;
        check_gains(k, &sw.gains)?;
        check_start(k, sw)?;
    }
    Ok(())
}

/// The path `swarm[k].keys…`.
fn swarm_path(k: usize, keys: &[&'static str]) -> Vec<Seg> {
    let mut path = vec![Key("swarm"), Index(k)];
    path.extend(keys.iter().map(|&key| Key(key)));
    path
}

/// A swarm's name is a short identifier, not a number (that reads as an index), and its own.
fn check_swarm_name(swarms: &[SwarmSpec], k: usize) -> Result<(), Problem> {
    let sw = &swarms[k];
    let valid_name = !sw.name.is_empty()
        && sw.name.len() <= 32
        && sw
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if !valid_name {
        return Err(problem(
            swarm_path(k, &["name"]),
            format!("swarm name `{}` is not usable", sw.name),
            "use 1 to 32 characters from A-Z a-z 0-9 _ - .",
        ));
    }
    if sw.name.parse::<usize>().is_ok() {
        return Err(problem(
            swarm_path(k, &["name"]),
            format!(
                "swarm name `{}` is a number, which reads as a swarm index",
                sw.name
            ),
            "start the name with a letter",
        ));
    }
    if let Some(first) = swarms[..k].iter().position(|o| o.name == sw.name) {
        return Err(problem(
            swarm_path(k, &["name"]),
            format!("swarm name `{}` is already used by swarm[{first}]", sw.name),
            "give every swarm its own name",
        ));
    }
    Ok(())
}

fn check_swarm_count(k: usize, sw: &SwarmSpec) -> Result<(), Problem> {
    if sw.count == 0 {
        return Err(problem(
            swarm_path(k, &["count"]),
            "count must be at least 1, got 0",
            "give the swarm one or more individuals",
        ));
    }
    if sw.count > 1 << 20 {
        return Err(problem(
            swarm_path(k, &["count"]),
            format!(
                "count = {} is more than lbcs supports per swarm (1048576)",
                sw.count
            ),
            "split the individuals over several swarms",
        ));
    }
    Ok(())
}

fn check_gains(k: usize, g: &GainsSpec) -> Result<(), Problem> {
    for (key, v) in [
        ("alpha", g.alpha),
        ("beta", g.beta),
        ("gamma", g.gamma),
        ("lambda", g.lambda),
        ("eta", g.eta),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(problem(
                swarm_path(k, &["gains", key]),
                format!("gain {key} must be a finite number ≥ 0, got {v}"),
                format!("set {key} to 0 or a positive value"),
            ));
        }
    }
    for (key, v) in [("mu", g.mu), ("phi", g.phi)] {
        if !v.is_finite() || v <= 0.0 {
            return Err(problem(
                swarm_path(k, &["gains", key]),
                format!("gain {key} must be a finite number > 0, got {v}"),
                format!("set {key} to a positive value (the paper uses 0.001)"),
            ));
        }
    }
    Ok(())
}

/// A start is a box to sample from or explicit positions, not both and not neither.
fn check_start(k: usize, sw: &SwarmSpec) -> Result<(), Problem> {
    match (&sw.start.bbox, &sw.start.positions) {
        (Some(_), Some(_)) => Err(problem(
            swarm_path(k, &["start", "positions"]),
            "start has both `box` and `positions`",
            "keep one of them",
        )),
        (None, None) => Err(problem(
            swarm_path(k, &["start"]),
            "start has neither `box` nor `positions`",
            "write start = { box = [[x0, y0], [x1, y1]], min_separation = 3.0 } or start = { positions = [[x, y], ...] }",
        )),
        (Some(b), None) => check_start_box(k, sw, b),
        (None, Some(ps)) => check_start_positions(k, sw, ps),
    }
}

fn check_start_box(k: usize, sw: &SwarmSpec, b: &[[f64; 2]; 2]) -> Result<(), Problem> {
    let start = |key: &'static str| swarm_path(k, &["start", key]);
    check_point(start("box"), b[0])?;
    check_point(start("box"), b[1])?;
    if !(b[0][0] < b[1][0] && b[0][1] < b[1][1]) {
        return Err(problem(
            start("box"),
            format!(
                "box [[{}, {}], [{}, {}]] is empty: the first corner must be below and left of the second",
                b[0][0], b[0][1], b[1][0], b[1][1]
            ),
            "write box = [[x_min, y_min], [x_max, y_max]]",
        ));
    }
    let sep = sw.start.min_separation.unwrap_or(2.0 * sw.radius * 1.5);
    if !sep.is_finite() || sep <= 2.0 * sw.radius {
        return Err(problem(
            start("min_separation"),
            format!(
                "min_separation = {sep} does not exceed the disk diameter 2 × radius = {}, so sampled individuals could overlap",
                2.0 * sw.radius
            ),
            format!("use min_separation > {}", 2.0 * sw.radius),
        ));
    }
    Ok(())
}

fn check_start_positions(k: usize, sw: &SwarmSpec, ps: &[[f64; 2]]) -> Result<(), Problem> {
    let start = |key: &'static str| swarm_path(k, &["start", key]);
    if sw.start.min_separation.is_some() {
        return Err(problem(
            start("min_separation"),
            "min_separation applies to a `box` start only",
            "remove min_separation or sample from a box",
        ));
    }
    if ps.len() != sw.count {
        return Err(problem(
            start("positions"),
            format!("{} positions are given but count = {}", ps.len(), sw.count),
            "give exactly `count` positions, or change count",
        ));
    }
    for (i, p) in ps.iter().enumerate() {
        let mut path = start("positions");
        path.push(Index(i));
        check_point(path, *p)?;
    }
    Ok(())
}

fn check_obstacles(obstacles: &[ObstacleSpec]) -> Result<(), Problem> {
    for (o, ob) in obstacles.iter().enumerate() {
        check_point(vec![Key("obstacle"), Index(o), Key("center")], ob.center)?;
        check_finite_pos(
            vec![Key("obstacle"), Index(o), Key("radius")],
            ob.radius,
            "the obstacle radius",
        )?;
    }
    Ok(())
}

fn check_monitor(m: &MonitorSpec, t_end: f64) -> Result<(), Problem> {
    if m.trajectory_every == 0 {
        return Err(problem(
            vec![Key("monitor"), Key("trajectory_every")],
            "trajectory_every must be at least 1",
            "use 1 to write positions at every step",
        ));
    }
    if m.verify_every == Some(0) {
        return Err(problem(
            vec![Key("monitor"), Key("verify_every")],
            "verify_every must be at least 1",
            "use 1 to re-evaluate L at every step, or leave it out for a stride chosen from N",
        ));
    }
    if !m.lyapunov_tolerance.is_finite() || m.lyapunov_tolerance < 0.0 {
        return Err(problem(
            vec![Key("monitor"), Key("lyapunov_tolerance")],
            format!(
                "lyapunov_tolerance must be a finite number ≥ 0, got {}",
                m.lyapunov_tolerance
            ),
            "use a small relative tolerance such as 1e-9",
        ));
    }
    match &m.snapshots {
        Some(times) => check_snapshots(times, t_end),
        None => Ok(()),
    }
}

/// The panels of `positions.png`: 1 to [`MAX_SNAPSHOTS`] times within the run.
fn check_snapshots(times: &[f64], t_end: f64) -> Result<(), Problem> {
    if times.is_empty() || times.len() > MAX_SNAPSHOTS {
        return Err(problem(
            vec![Key("monitor"), Key("snapshots")],
            format!(
                "snapshots must list 1 to {MAX_SNAPSHOTS} times, got {}",
                times.len()
            ),
            format!(
                "leave it out for the default {:?}",
                default_snapshots(t_end)
            ),
        ));
    }
    for (i, &t) in times.iter().enumerate() {
        if !t.is_finite() || t < 0.0 || t > t_end {
            return Err(problem(
                vec![Key("monitor"), Key("snapshots"), Index(i)],
                format!("snapshot time {t} is outside the run [0, t_end = {t_end}]"),
                "use times between 0 and t_end",
            ));
        }
    }
    Ok(())
}

fn check_supervision(sup: &SupervisionSpec) -> Result<(), Problem> {
    for (key, v) in [
        ("startup_timeout_ms", sup.startup_timeout_ms),
        ("stall_timeout_ms", sup.stall_timeout_ms),
    ] {
        if v == 0 || v > 3_600_000 {
            return Err(problem(
                vec![Key("supervision"), Key(key)],
                format!("{key} must be between 1 and 3600000 ms, got {v}"),
                "use a few thousand milliseconds",
            ));
        }
    }
    if sup.max_restarts > 1000 {
        return Err(problem(
            vec![Key("supervision"), Key("max_restarts")],
            format!(
                "max_restarts must be at most 1000, got {}",
                sup.max_restarts
            ),
            "use a small number such as 3",
        ));
    }
    Ok(())
}

fn check_faults(s: &Scenario) -> Result<(), Problem> {
    for (i, f) in s.fault.iter().enumerate() {
        check_fault_target(&s.swarm, i, f)?;
        check_fault_when(i, f)?;
        check_fault_within_run(&s.time, i, f)?;
        check_fault_duration(i, f)?;
    }
    Ok(())
}

/// The path `fault[i].key`.
fn fault_path(i: usize, key: &'static str) -> Vec<Seg> {
    vec![Key("fault"), Index(i), Key(key)]
}

fn check_fault_target(swarms: &[SwarmSpec], i: usize, f: &FaultSpec) -> Result<(), Problem> {
    if fault_target(swarms, &f.target).is_some() {
        return Ok(());
    }
    let names: Vec<String> = swarms.iter().map(|w| format!("agent:{}", w.name)).collect();
    let indices = match swarms.len() {
        1 => "agent:0".to_string(),
        n => format!("agent:0 … agent:{}", n - 1),
    };
    Err(problem(
        fault_path(i, "target"),
        format!(
            "fault target `{}` names no process of this run (its swarms are {})",
            f.target,
            names.join(", ")
        ),
        format!(
            "use one of {}, {indices}, monitor or world",
            names.join(", ")
        ),
    ))
}

/// A fault says when it happens: at a step, or (the world's signals only) at a round.
fn check_fault_when(i: usize, f: &FaultSpec) -> Result<(), Problem> {
    match (f.at_step, f.at_round) {
        (None, None) => Err(problem(
            vec![Key("fault"), Index(i)],
            "the fault says neither when (at_step) nor at which round (at_round)",
            "add at_step = N (or at_round = R for kill, term and stop)",
        )),
        (Some(_), Some(_)) => Err(problem(
            fault_path(i, "at_round"),
            "the fault has both at_step and at_round",
            "keep one of them",
        )),
        (None, Some(_))
            if !matches!(
                f.action,
                FaultAction::Kill | FaultAction::Term | FaultAction::Stop
            ) =>
        {
            Err(problem(
                fault_path(i, "at_round"),
                format!(
                    "at_round works with kill, term and stop (the world's signals), not with `{}`, which the agent carries out when it publishes a step",
                    f.action.name()
                ),
                "use at_step = N",
            ))
        }
        _ => Ok(()),
    }
}

/// A fixed-step run knows its steps and rounds: a fault beyond them would never happen.
fn check_fault_within_run(t: &TimeSpec, i: usize, f: &FaultSpec) -> Result<(), Problem> {
    let steps = (t.integrator != Integrator::Dopri5).then(|| fixed_steps(t));
    if let (Some(steps), Some(step)) = (steps, f.at_step)
        && step > steps
    {
        return Err(problem(
            fault_path(i, "at_step"),
            format!(
                "at_step = {step} is beyond the run, which has {steps} steps (t_end = {} / dt = {})",
                t.t_end, t.dt
            ),
            format!("use a step between 0 and {steps}"),
        ));
    }
    let rounds = steps.map(|n| n * rounds_per_step(t.integrator));
    if let (Some(rounds), Some(round)) = (rounds, f.at_round)
        && round > rounds
    {
        return Err(problem(
            fault_path(i, "at_round"),
            format!("at_round = {round} is beyond the run, which has {rounds} rounds"),
            format!("use a round between 0 and {rounds}"),
        ));
    }
    Ok(())
}

fn check_fault_duration(i: usize, f: &FaultSpec) -> Result<(), Problem> {
    match (f.action.needs_duration(), f.duration_ms) {
        (true, None) | (true, Some(0)) => Err(problem(
            fault_path(i, "duration_ms"),
            format!(
                "action `{}` needs duration_ms > 0 (how long to {})",
                f.action.name(),
                if f.action == FaultAction::Stop {
                    "keep the process stopped"
                } else {
                    "delay each publish"
                }
            ),
            "add duration_ms = 500, for example (duration_ms=500 in a --fault flag)",
        )),
        (false, Some(_)) => Err(problem(
            fault_path(i, "duration_ms"),
            format!(
                "duration_ms applies to stop and delay only, not to `{}`",
                f.action.name()
            ),
            "remove duration_ms",
        )),
        _ => Ok(()),
    }
}
