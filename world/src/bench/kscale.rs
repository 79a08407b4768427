//! (f) Many swarms on few cores: K swarms of 8 individuals (a ring of starts, each heading
//! for the opposite side) for K = 2 … 64, `run` against `reference`, and the round against
//! the floor of K processes that do nothing but a futex barrier (`super::barrier`), placed as
//! `run` places its agents: the floor of one process per swarm. Where `run` gives its agent
//! processes several swarms each (past 4 swarms, see `placement::SwarmsPerAgent`), the row
//! also has the barrier of as many processes as `run` had, its own floor.
//!
//! `run`'s rate "after start-up" comes from the agents' own round times (`--round-times`):
//! the rounds after the first over the slowest agent's time for them, as the model rows
//! measure it, so that the start-up, which has a row of its own (a run of one step, spawn to
//! exit), does not dilute it. (It was the extra rounds of the long run over its extra wall
//! time against the run of one step; with start-ups that vary by a second that difference
//! once gave 72,476 rounds/s at K = 32, beyond any bound.) `reference`'s rate is its rounds
//! over its own integration time (`wall_s` of its summary), which leaves out its process
//! start and its plots. Each runs twice, A B B A, and the faster of each counts.

use std::path::Path;
use std::time::Instant;

use lbcs::error::Failure;
use lbcs::rundir::Summary;
use serde::Serialize;

use super::payload::{PeerCpus, Transport};
use super::runs::{finish, read_agent_processes, read_placement, read_summary, world};
use super::stats::read_agent_laps;

pub const INDIVIDUALS: usize = 8;

#[derive(Debug, Clone, Serialize)]
pub struct KRow {
    pub swarms: usize,
    pub placement: String,
    /// The agent processes that served the K swarms.
    pub agent_processes: usize,
    /// Spawn to exit of a `run` of one step.
    pub startup_s: f64,
    pub run_rounds_per_s: f64,
    pub reference_rounds_per_s: f64,
    pub ratio: f64,
    /// Sleeps in the kernel per agent process and round (each ended by one wake-up).
    pub wake_ups_per_round: f64,
    /// The mean round of `run` after start-up, and of the futex barrier of K processes.
    pub run_round_us: f64,
    pub floor_round_us: f64,
    /// The mean round of the futex barrier of `agent_processes` processes (the same as
    /// `floor_round_us` where that is K; none for a single process, which has no barrier).
    pub processes_floor_round_us: Option<f64>,
    /// The futex barrier's rounds/s over `reference`'s: the run / reference that a run whose
    /// rounds cost nothing but the barrier would reach, no model work nor exchange. A
    /// target above it cannot be met on this machine.
    pub barrier_bound: f64,
    /// `lyapunov.csv` of the run equals the reference's byte for byte.
    pub identical: bool,
    /// Violations the reference's monitor found: a ring that diverged (any but 0) times a
    /// monitor reporting every step, not the runtime.
    pub violations: u64,
}

/// The step of the ring's rk4. At 0.05 (the step the many-swarms issue was filed with) the
/// ring diverged in its first step at K = 32 (L rose 73,000-fold, speeds reached 10⁶, then
/// positions went non-finite), and at 0.01 it still did at K = 64 (L rose 8-fold in the first
/// step, two individuals overlapped), so those rows measured a monitor writing violations at
/// every step. At 0.005 L falls over the whole 20 s for every K up to 64; the row's
/// `violations` column shows it stays so. The step sets no cost: a row runs a number of
/// rounds, not of simulated seconds.
const DT: f64 = 0.005;

/// The ring of `swarms` swarms for `t_end` simulated seconds.
fn ring_scenario(swarms: usize, t_end: f64) -> String {
    let radius = 10.0 * swarms as f64 / std::f64::consts::PI + 20.0;
    let mut s = format!(
        "name = \"ring-{swarms}\"\nseed = 1\n[time]\nt_end = {t_end}\ndt = {DT}\nintegrator = \"rk4\"\n\
         [monitor]\non_violation = \"continue\"\nsnapshots = [0.0]\n"
    );
    for k in 0..swarms {
        let a = std::f64::consts::TAU * k as f64 / swarms as f64;
        let (cx, cy) = (radius * a.cos(), radius * a.sin());
        s.push_str(&format!(
            "[[swarm]]\nname = \"s{k}\"\ncount = {INDIVIDUALS}\n\
             target = {{ center = [{:.3}, {:.3}], radius = 0.5 }}\n\
             start = {{ box = [[{:.3}, {:.3}], [{:.3}, {:.3}]], min_separation = 3.0 }}\n",
            -cx,
            -cy,
            cx - 6.0,
            cy - 6.0,
            cx + 6.0,
            cy + 6.0
        ));
    }
    s
}

/// One command of the row to its end; its wall time and run directory.
fn timed(
    dir: &Path,
    name: &str,
    command: &str,
    scenario: &Path,
    extra: &[String],
) -> Result<(f64, std::path::PathBuf), Failure> {
    let out = dir.join(name);
    let mut cmd = world()?;
    cmd.args([command, "--json", "-q"])
        .arg(scenario)
        .arg("--out")
        .arg(&out)
        .args(extra);
    let t0 = Instant::now();
    finish(cmd, &format!("the K-scaling {name}"))?;
    Ok((t0.elapsed().as_secs_f64(), out))
}

pub fn measure(run_id: &str, swarms: usize, steps: u64, scratch: &Path) -> Result<KRow, Failure> {
    let dir = scratch.join(run_id);
    std::fs::create_dir_all(&dir).map_err(|e| lbcs::error::io_failure("create", &dir, e))?;
    let write = |name: &str, t_end: f64| {
        let file = dir.join(name);
        std::fs::write(&file, ring_scenario(swarms, t_end))
            .map_err(|e| lbcs::error::io_failure("write", &file, e))?;
        Ok::<_, Failure>(file)
    };
    let long = write("long.toml", steps as f64 * DT)?;
    let one = write("one.toml", DT)?;
    let run_one = timed(&dir, "run-one", "run", &one, &run_ids(run_id, "one"))?;
    let long = long_runs(&dir, run_id, swarms, &long)?;
    let floor_round_us = barrier_floor(run_id, swarms, &long, &dir)?;
    let processes_floor_round_us = match long.agent_processes {
        1 => None,
        p if p == swarms => Some(floor_round_us),
        p => Some(barrier_floor(&format!("{run_id}-p"), p, &long, &dir)?),
    };
    let _ = std::fs::remove_dir_all(&dir);
    Ok(KRow {
        swarms,
        placement: long.placement,
        agent_processes: long.agent_processes,
        startup_s: run_one.0,
        run_rounds_per_s: long.run_rate,
        reference_rounds_per_s: long.reference_rate,
        ratio: long.run_rate / long.reference_rate,
        wake_ups_per_round: long.wake_ups_per_round,
        run_round_us: 1e6 / long.run_rate,
        floor_round_us,
        processes_floor_round_us,
        barrier_bound: 1e6 / floor_round_us / long.reference_rate,
        identical: long.identical,
        violations: long.violations,
    })
}

fn run_ids(run_id: &str, tag: &str) -> Vec<String> {
    vec!["--run-id".to_string(), format!("{run_id}-{tag}")]
}

/// What the long ring's `reference` and `run` measured.
struct LongRuns {
    reference_rate: f64,
    /// The faster run's rounds/s after start-up, its wake-ups, its placement, its agent
    /// processes and rounds.
    run_rate: f64,
    wake_ups_per_round: f64,
    placement: String,
    agent_processes: usize,
    rounds: u64,
    identical: bool,
    violations: u64,
}

/// `reference` and `run` of the long ring, A B B A, the faster of each counting (as in the
/// model rows): on this VM a single run of either can lose a third to a neighbour, and the
/// ratio would take it for lbcs's.
fn long_runs(dir: &Path, run_id: &str, swarms: usize, long: &Path) -> Result<LongRuns, Failure> {
    let run = |n: usize| {
        let mut args = run_ids(run_id, &format!("long-{n}"));
        let laps = dir.join(format!("run-{n}-agent-{{k}}.laps"));
        args.push(format!("--agent-arg=--round-times={}", laps.display()));
        Ok::<_, Failure>(timed(dir, &format!("run-{n}"), "run", long, &args)?.1)
    };
    let reference = |n: usize| {
        Ok::<_, Failure>(timed(dir, &format!("reference-{n}"), "reference", long, &[])?.1)
    };
    let outs = [reference(1)?, run(1)?, run(2)?, reference(2)?];
    let lyapunov = |out: &Path| std::fs::read(out.join("lyapunov.csv")).ok();
    let reference_log = lyapunov(&outs[0]);
    let identical =
        reference_log.is_some() && outs[1..].iter().all(|out| lyapunov(out) == reference_log);
    let (first, second) = (read_summary(&outs[0])?, read_summary(&outs[3])?);
    let rate = |s: &Summary| s.rounds as f64 / s.wall_s.max(1e-9);
    let processes = read_agent_processes(&outs[1])?;
    let (a, b) = (
        agent_rounds(dir, 1, swarms, processes)?,
        agent_rounds(dir, 2, swarms, processes)?,
    );
    // `outs[n]` is the n-th run.
    let (wake_ups_per_round, run_rate, n) = if a.1 >= b.1 {
        (a.0, a.1, 1)
    } else {
        (b.0, b.1, 2)
    };
    Ok(LongRuns {
        reference_rate: rate(&first).max(rate(&second)),
        run_rate,
        wake_ups_per_round,
        placement: read_placement(&outs[n])?,
        agent_processes: processes,
        rounds: read_summary(&outs[n])?.rounds,
        identical,
        violations: first.violations,
    })
}

/// The mean round of `processes` processes doing only the futex barrier, placed as `run`
/// placed its agents, for about as many rounds; the faster of two, as a floor should be (a
/// single one, slowed by a neighbour, once put a run above its bound).
fn barrier_floor(
    run_id: &str,
    processes: usize,
    long: &LongRuns,
    dir: &Path,
) -> Result<f64, Failure> {
    let cpus = match long.placement.as_str() {
        "pack" => PeerCpus::Shared,
        "spread" => PeerCpus::OnePerPeer,
        _ => PeerCpus::Scheduler,
    };
    let barrier = |n: usize| {
        super::payload::measure(
            Transport::Barrier,
            &format!("{run_id}-floor-{n}"),
            processes,
            // The barrier exchanges no state; a peer still takes an individual count.
            1,
            (long.rounds as usize).clamp(200, 4_000),
            cpus,
            dir,
        )
        .map(|(floor, ..)| floor.mean_us)
    };
    Ok(barrier(1)?.min(barrier(2)?))
}

/// From every swarm's rounds after the first in the `n`-th run: the sleeps per agent process
/// and round (a process that serves several swarms counts each of its sleeps once, for one
/// of them), and the rounds per second of the slowest swarm (in lockstep every swarm does
/// every round, and the run goes at the pace of the one that took longest).
fn agent_rounds(
    dir: &Path,
    n: usize,
    swarms: usize,
    processes: usize,
) -> Result<(f64, f64), Failure> {
    let (mut sleeps, mut rounds) = (0u64, 0u64);
    let mut slowest = (0u64, 0usize);
    for k in 0..swarms {
        let laps = read_agent_laps(&dir.join(format!("run-{n}-agent-{k}.laps")))
            .map_err(Failure::runtime)?;
        let laps = laps.get(1..).unwrap_or_default();
        sleeps += laps.iter().map(|l| u64::from(l.sleeps)).sum::<u64>();
        rounds += laps.len() as u64;
        let busy: u64 = laps.iter().map(|l| l.ns).sum();
        if busy >= slowest.0 {
            slowest = (busy, laps.len());
        }
    }
    if slowest.0 == 0 {
        return Err(Failure::runtime(
            "bench: the K-scaling run took no measurable time",
        ));
    }
    let rate = slowest.1 as f64 / (slowest.0 as f64 * 1e-9);
    // `rounds` counts every swarm's; each process did a K-th of them per swarm it serves.
    let process_rounds = rounds as f64 * processes as f64 / swarms as f64;
    Ok((sleeps as f64 / process_rounds.max(1.0), rate))
}
