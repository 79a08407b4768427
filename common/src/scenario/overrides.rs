//! Command-line values that override the file (DESIGN §5), each remembered with its flag so
//! that a message about it names the flag instead of the file.

use super::chaos::{MAX_CHAOS, chaos_faults};
use super::diagnostics::{Problem, Seg};
use super::schema::{RestartPolicy, Scenario};
use crate::fault::FaultSpec;
use crate::integrate::Integrator;

/// Command-line values that override the file (DESIGN §5).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub dt: Option<f64>,
    pub t_end: Option<f64>,
    pub integrator: Option<String>,
    pub restart: Option<String>,
    pub window: Option<u64>,
    pub faults: Vec<String>,
    /// `--chaos N`: N random faults drawn from the scenario's seed.
    pub chaos: Option<u32>,
}

/// The fields set by a flag, each with the flag (a prefix path: `fault[3]` covers its keys).
pub(super) type FromFlag = Vec<(Vec<Seg>, &'static str)>;

/// Writes the flags' values into the scenario and records in `from_flag` which fields they set.
pub(super) fn apply_overrides(
    s: &mut Scenario,
    o: &Overrides,
    from_flag: &mut FromFlag,
) -> Result<(), Problem> {
    apply_values(s, o, from_flag)?;
    for (i, text) in o.faults.iter().enumerate() {
        apply_fault(s, i, text, from_flag)?;
    }
    if let Some(n) = o.chaos {
        apply_chaos(s, n, from_flag)?;
    }
    Ok(())
}

/// A problem with a flag's own value (the file does not come into it).
fn flag_problem(flag: &'static str, path: Vec<Seg>, what: String, fix: &str) -> Problem {
    Problem {
        path,
        flag: Some(flag),
        related: Vec::new(),
        what,
        fix: Some(fix.to_string()),
    }
}

/// `--dt`, `--t-end`, `--integrator`, `--restart` and `--window`.
fn apply_values(s: &mut Scenario, o: &Overrides, from_flag: &mut FromFlag) -> Result<(), Problem> {
    if let Some(dt) = o.dt {
        s.time.dt = dt;
        from_flag.push((vec![Seg::Key("time"), Seg::Key("dt")], "--dt"));
    }
    if let Some(t) = o.t_end {
        s.time.t_end = t;
        from_flag.push((vec![Seg::Key("time"), Seg::Key("t_end")], "--t-end"));
    }
    if let Some(name) = &o.integrator {
        s.time.integrator = Integrator::parse(name).ok_or_else(|| {
            flag_problem(
                "--integrator",
                vec![Seg::Key("time"), Seg::Key("integrator")],
                format!("unknown integrator `{name}`"),
                "use one of euler, rk4, dopri5",
            )
        })?;
    }
    if let Some(r) = &o.restart {
        s.supervision.restart = RestartPolicy::parse(r).ok_or_else(|| {
            flag_problem(
                "--restart",
                vec![Seg::Key("supervision"), Seg::Key("restart")],
                format!("unknown restart policy `{r}`"),
                "use never or on-failure",
            )
        })?;
    }
    if let Some(w) = o.window {
        s.lockstep.window = w;
        from_flag.push((vec![Seg::Key("lockstep"), Seg::Key("window")], "--window"));
    }
    Ok(())
}

/// The `i`-th `--fault` flag, appended to the file's faults.
fn apply_fault(
    s: &mut Scenario,
    i: usize,
    text: &str,
    from_flag: &mut FromFlag,
) -> Result<(), Problem> {
    let fault = FaultSpec::parse(text).map_err(|what| {
        flag_problem(
            "--fault",
            vec![Seg::Key("fault"), Seg::Index(s.fault.len())],
            format!("fault #{} `{text}`: {what}", i + 1),
            "write it as \"ACTION TARGET at_step=N|at_round=R [duration_ms=MS]\", e.g. \"kill agent:red at_step=500\"",
        )
    })?;
    from_flag.push((
        vec![Seg::Key("fault"), Seg::Index(s.fault.len())],
        "--fault",
    ));
    s.fault.push(fault);
    Ok(())
}

/// `--chaos N`: N faults drawn from the seed, appended after the file's and the flags'.
fn apply_chaos(s: &mut Scenario, n: u32, from_flag: &mut FromFlag) -> Result<(), Problem> {
    if !(1..=MAX_CHAOS).contains(&n) {
        return Err(flag_problem(
            "--chaos",
            vec![Seg::Key("fault")],
            format!("--chaos {n} is out of range"),
            "draw 1 to 100 random faults",
        ));
    }
    for f in chaos_faults(s, n) {
        from_flag.push((
            vec![Seg::Key("fault"), Seg::Index(s.fault.len())],
            "--chaos",
        ));
        s.fault.push(f);
    }
    Ok(())
}
