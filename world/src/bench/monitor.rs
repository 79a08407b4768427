//! The price of the monitor's own checks: its share of a run's CPU time with them (the
//! default: digests, T, the collision sets by a k-d tree at every step, the whole model every
//! `verify_every` steps) next to the monitor that believes the agents' headers
//! (`lbcs-monitor --trust-agents`, what it did before it had checks), on the same scenario.

use std::path::Path;

use lbcs::error::Failure;
use serde::Serialize;

use super::runs::{children_cpu_s, finish, read_summary, two_swarms_scenario, world};

/// One N, both monitors.
#[derive(Debug, Clone, Serialize)]
pub struct MonitorCost {
    pub individuals: usize,
    pub steps: u64,
    /// The stride of the full re-evaluation the scenario resolved to.
    pub verify_every: u64,
    pub checked: MonitorRun,
    pub trusting: MonitorRun,
}

/// One `lbcs-world run`.
#[derive(Debug, Clone, Serialize)]
pub struct MonitorRun {
    /// The monitor's CPU time (its summary's `monitor_cpu_s`).
    pub monitor_cpu_s: f64,
    /// The CPU time of the whole run: world, agents and monitor.
    pub run_cpu_s: f64,
    /// `monitor_cpu_s / run_cpu_s`.
    pub share: f64,
    pub wall_s: f64,
}

/// Runs the two-swarm scenario of N = `individuals` for `steps` steps with each monitor.
pub fn measure(
    run_id: &str,
    individuals: usize,
    steps: u64,
    scratch: &Path,
) -> Result<MonitorCost, Failure> {
    let dir = scratch.join(run_id);
    std::fs::create_dir_all(&dir).map_err(|e| lbcs::error::io_failure("create", &dir, e))?;
    let file = dir.join("scenario.toml");
    std::fs::write(&file, two_swarms_scenario(individuals, steps))
        .map_err(|e| lbcs::error::io_failure("write", &file, e))?;
    let verify_every = lbcs::scenario::load(Some(&file), &Default::default())?
        .scenario
        .monitor
        .verify_every
        .unwrap_or(1);
    let one = |trust: bool| -> Result<MonitorRun, Failure> {
        let out = dir.join(if trust { "trusting" } else { "checked" });
        let mut cmd = world()?;
        cmd.args(["run", "--json", "-q", "--run-id", run_id])
            .arg(&file)
            .arg("--out")
            .arg(&out);
        if trust {
            cmd.arg("--monitor-arg=--trust-agents");
        }
        let (t0, cpu0) = (std::time::Instant::now(), children_cpu_s());
        finish(cmd, &format!("the run at N = {individuals}"))?;
        let wall_s = t0.elapsed().as_secs_f64();
        let run_cpu_s = children_cpu_s() - cpu0;
        let summary = read_summary(&out)?;
        if summary.violations != 0 {
            return Err(Failure::runtime(format!(
                "bench: the run at N = {individuals} reported {} violations: {}",
                summary.violations, summary.reason
            )));
        }
        let monitor_cpu_s = summary.monitor_cpu_s.unwrap_or(f64::NAN);
        Ok(MonitorRun {
            monitor_cpu_s,
            run_cpu_s,
            share: monitor_cpu_s / run_cpu_s,
            wall_s,
        })
    };
    let checked = one(false)?;
    let trusting = one(true)?;
    Ok(MonitorCost {
        individuals,
        steps,
        verify_every,
        checked,
        trusting,
    })
}

/// The table for BENCHMARKS.md and the bench's report.
pub fn markdown(rows: &[MonitorCost], paper_checked_s: f64, paper_trusting_s: f64) -> String {
    let mut s = String::from(
        "\nThe monitor's own checks (digests, T and the collision sets at every step, the whole \
         model every `verify_every` steps) against a monitor that believes the agents' headers \
         (`--trust-agents`): its share of the run's CPU time.\n\n\
         | N | steps | verify_every | monitor CPU, checked | share | monitor CPU, trusting | share |\n\
         |---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.3} s | {:.1} % | {:.3} s | {:.1} % |\n",
            r.individuals,
            r.steps,
            r.verify_every,
            r.checked.monitor_cpu_s,
            100.0 * r.checked.share,
            r.trusting.monitor_cpu_s,
            100.0 * r.trusting.share,
        ));
    }
    s.push_str(&format!(
        "\nPaper scenario end to end with the checks: {paper_checked_s:.3} s, against {paper_trusting_s:.3} s \
         with a trusting monitor ({:.2}×).\n",
        paper_checked_s / paper_trusting_s
    ));
    s
}
