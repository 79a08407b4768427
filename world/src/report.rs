//! What `lbcs-world` prints for people (and the JSON of `eval`).

use std::path::Path;

use lbcs::integrate::Integrator;
use lbcs::rundir::{Closest, Summary, Verdict};
use lbcs::scenario::Resolved;
use serde_json::json;

/// Draws the run directory's plots with `lbcs-monitor plot` (the monitor owns the plotting);
/// a missing monitor binary costs the pictures, not the run.
pub fn draw_plots(dir: &Path) {
    monitor_tool("plot", dir, "draw the plots");
}

/// With `[monitor] mcap = true`, exports the finished run directory with `lbcs-monitor
/// export` (after the world's own events are in `events.jsonl`).
pub fn export_mcap(dir: &Path, r: &Resolved) {
    if r.scenario.monitor.mcap {
        monitor_tool("export", dir, "export the run to MCAP");
    }
}

fn monitor_tool(subcommand: &str, dir: &Path, what: &str) {
    let monitor = crate::children::sibling_binary("lbcs-monitor");
    match std::process::Command::new(&monitor)
        .arg(subcommand)
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .status()
    {
        Ok(s) if s.success() => {}
        Ok(s) => tracing::warn!(
            "cannot {what} ({s}); do it again with `lbcs-monitor {subcommand} {}`",
            dir.display()
        ),
        Err(e) => tracing::warn!("cannot run `{}` to {what}: {e}", monitor.display()),
    }
}

/// One paragraph on what a valid scenario describes (`check`).
pub fn describe(r: &Resolved, label: &str) -> String {
    let s = &r.scenario;
    let swarms: Vec<String> = s
        .swarm
        .iter()
        .map(|w| format!("{} ({} × r {})", w.name, w.count, w.radius))
        .collect();
    let steps = match s.time.integrator {
        Integrator::Dopri5 => format!(
            "adaptive steps (rtol {:e}, atol {:e})",
            s.time.rtol, s.time.atol
        ),
        _ => format!("{} steps of dt {}", r.fixed_steps(), s.time.dt),
    };
    format!(
        "ok: {label} is valid: scenario `{}`, {} swarm(s) [{}], {} obstacle(s), {} to t = {} with {}",
        s.name,
        s.swarm.len(),
        swarms.join(", "),
        s.obstacle.len(),
        steps,
        s.time.t_end,
        s.time.integrator.name()
    )
}

/// `eval`: L, ∇L and the parts at the start configuration (DESIGN §5).
pub fn eval_json(r: &Resolved) -> String {
    let e = r.model.evaluate(&r.start);
    let pairs = |p: &lbcs::model::SwarmPositions| -> Vec<[f64; 2]> {
        p.xs.iter().zip(&p.ys).map(|(x, y)| [*x, *y]).collect()
    };
    let swarms: Vec<_> = r
        .scenario
        .swarm
        .iter()
        .enumerate()
        .map(|(k, w)| {
            json!({
                "name": w.name,
                "centroid": [e.swarms[k].centroid.x, e.swarms[k].centroid.y],
                "T": e.swarms[k].t,
                "S": e.swarms[k].s,
                "grad": pairs(&e.gradients[k]),
                "velocity": pairs(&e.velocities[k]),
            })
        })
        .collect();
    let finite = |v: f64| if v.is_finite() { json!(v) } else { json!(null) };
    let v = json!({
        "L": e.lyapunov,
        "min_q": finite(e.min_q),
        "min_w": finite(e.min_w),
        "min_o": finite(e.min_o),
        "swarms": swarms,
    });
    serde_json::to_string_pretty(&v).unwrap_or_default()
}

/// A time for people: four decimals at most, no trailing zeros (`summary.json` has it exact).
fn short_time(t: f64) -> String {
    let s = format!("{t:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.to_string() }
}

/// The end-of-run summary: human text on stdout, or `summary.json` with `--json`.
pub fn print_summary(s: &Summary, dir: &Path, json: bool) {
    if json {
        lbcs::cli::print_stdout(&format!(
            "{}\n",
            serde_json::to_string_pretty(s).unwrap_or_default()
        ));
        return;
    }
    let verdict = match s.verdict {
        Verdict::Ok => "OK".to_string(),
        other => format!("{other:?}").to_uppercase(),
    };
    let mut out = format!(
        "{verdict}{}\n  L: {:.6e} → {:.6e} over {} steps to t = {} ({}, dt {})\n",
        if s.reason.is_empty() {
            String::new()
        } else {
            format!(": {}", s.reason)
        },
        s.l_initial,
        s.l_final,
        s.steps,
        s.t_end,
        s.integrator,
        s.dt,
    );
    let closest = |c: &Option<Closest>| {
        c.map_or_else(
            || "—".to_string(),
            |c| format!("{:.4} at t = {}", c.gap, short_time(c.t)),
        )
    };
    out.push_str(&format!(
        "  closest approach, edge to edge: within a swarm {}; between swarms {}; to an obstacle {}\n",
        closest(&s.clearance.within_swarm),
        closest(&s.clearance.between_swarms),
        closest(&s.clearance.obstacle),
    ));
    for (name, arrived) in &s.arrived {
        let d = s.final_centroid_distance.get(name).and_then(|v| v.as_f64());
        let entered = s.arrival_t.get(name).and_then(|v| v.as_f64());
        out.push_str(&format!(
            "  swarm {name}: {}; ends {} from its target{}\n",
            entered.map_or_else(
                || "never entered its target disk".to_string(),
                |t| format!("centroid entered its target disk at t = {}", short_time(t))
            ),
            d.map_or_else(|| "—".into(), |d| format!("{d:.4e}")),
            if arrived.as_bool() == Some(true) {
                ""
            } else {
                ", NOT arrived"
            }
        ));
    }
    if s.rejected_steps > 0 || s.integrator == "dopri5" {
        out.push_str(&format!(
            "  steps: {} accepted, {} rejected\n",
            s.accepted_steps, s.rejected_steps
        ));
    }
    out.push_str(&format!(
        "  wall {:.3} s, {} rounds, {:.0} rounds/s; restarts {}, faults {}, violations {}\n  results: {}",
        s.wall_s,
        s.rounds,
        s.rounds_per_s,
        s.restarts,
        s.faults,
        s.violations,
        dir.display()
    ));
    lbcs::cli::print_stdout(&format!("{out}\n"));
}
