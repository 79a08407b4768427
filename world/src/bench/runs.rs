//! Measurements that run the real binaries: (b) the lockstep round with the null controller,
//! (d) steps per second of the full model, `run` against `reference`, and (e) the paper
//! scenario end to end.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use lbcs::error::Failure;
use lbcs::rundir::files::{META_JSON, SUMMARY_JSON};
use lbcs::rundir::{Meta, Summary};
use serde::Serialize;

use super::stats::{Latency, Recorder, read_agent_laps, record_agent_file};
use crate::placement::Placement;

const FOUR_SWARMS: &str = include_str!("../../../scenarios/four-swarms.toml");

pub(crate) fn world() -> Result<Command, Failure> {
    let exe = std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("bench: cannot find lbcs-world itself: {e}")))?;
    let mut c = Command::new(exe);
    c.stdin(Stdio::null()).stdout(Stdio::null());
    Ok(c)
}

/// Runs a world command to its end; exit 1 (a failed verdict) is expected of null-controller
/// runs, whose swarms never move to their targets.
pub(crate) fn finish(mut cmd: Command, what: &str) -> Result<(), Failure> {
    let status = cmd
        .status()
        .map_err(|e| Failure::runtime(format!("bench: cannot start {what}: {e}")))?;
    match status.code() {
        Some(0 | 1) => Ok(()),
        _ => Err(Failure::runtime(format!("bench: {what} {status}"))),
    }
}

/// CPU seconds (user + system) of every finished child and their reaped descendants.
pub(crate) fn children_cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct it is given; zeroed is a valid rusage.
    let ru = unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru);
        ru
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(ru.ru_utime) + s(ru.ru_stime)
}

/// A JSON file of a run directory: `summary.json` or `meta.json`.
fn read_run_file<T: serde::de::DeserializeOwned>(dir: &Path, name: &str) -> Result<T, Failure> {
    let p = dir.join(name);
    let text = std::fs::read_to_string(&p).map_err(|e| lbcs::error::io_failure("read", &p, e))?;
    serde_json::from_str(&text)
        .map_err(|e| Failure::runtime(format!("bench: `{}` cannot be read: {e}", p.display())))
}

pub(crate) fn read_summary(dir: &Path) -> Result<Summary, Failure> {
    read_run_file(dir, SUMMARY_JSON)
}

/// The placement a run's `meta.json` records.
pub(crate) fn read_placement(dir: &Path) -> Result<String, Failure> {
    read_meta(dir, "placement", |m| m.placement)
}

/// How many agent processes served the run in `dir` (`meta.json`).
pub(crate) fn read_agent_processes(dir: &Path) -> Result<usize, Failure> {
    read_meta(dir, "agent_processes", |m| m.agent_processes)
}

/// A field of a run's `meta.json` that a distributed run always records.
fn read_meta<T>(
    dir: &Path,
    field: &str,
    get: impl FnOnce(Meta) -> Option<T>,
) -> Result<T, Failure> {
    get(read_run_file(dir, META_JSON)?).ok_or_else(|| {
        Failure::runtime(format!(
            "bench: `{}` has no {field}",
            dir.join(META_JSON).display()
        ))
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct Lockstep {
    pub swarms: usize,
    /// Agents pinned one per CPU (`lbcs-world run --pin`).
    pub pinned: bool,
    /// Agents and monitor woken by the doorbell page (else `run --no-doorbells`: by
    /// iceoryx2's events, as across hosts).
    pub doorbells: bool,
    pub window: u64,
    pub rounds: u64,
    pub latency: Latency,
}

/// A distributed run of the paper scenario (K = 2) or of `four-swarms` (K = 4) with the null
/// controller in every agent; the agents' round times, after warm-up, all in one histogram.
pub fn lockstep(
    run_id: &str,
    swarms: usize,
    pinned: bool,
    doorbells: bool,
    t_end: f64,
    scratch: &Path,
    keep_trace: Option<&Path>,
) -> Result<Lockstep, Failure> {
    let dir = scratch.join(run_id);
    let file = null_controller_scenario(&dir, swarms)?;
    let placement = if pinned {
        Placement::Spread
    } else {
        Placement::Scheduler
    };
    let mut cmd = null_controller_run(run_id, &file, t_end, placement, &dir)?;
    if !doorbells {
        cmd.arg("--no-doorbells");
    }
    if keep_trace.is_some() {
        cmd.arg("--trace");
    }
    finish(cmd, &format!("the K = {swarms} null-controller run"))?;
    if let Some(to) = keep_trace {
        let from = dir.join("run").join(lbcs::trace::TRACE_JSON);
        std::fs::rename(&from, to).map_err(|e| lbcs::error::io_failure("move", &from, e))?;
    }
    let result = null_controller_result(&dir, swarms, pinned, doorbells);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Writes the scenario of a null-controller run with `swarms` swarms into `dir` (created).
pub(crate) fn null_controller_scenario(
    dir: &Path,
    swarms: usize,
) -> Result<std::path::PathBuf, Failure> {
    std::fs::create_dir_all(dir).map_err(|e| lbcs::error::io_failure("create", dir, e))?;
    let text = match swarms {
        2 => lbcs::scenario::PAPER_TOML
            .replace("on_violation = \"abort\"", "on_violation = \"continue\""),
        4 => format!("{FOUR_SWARMS}\n[monitor]\non_violation = \"continue\"\n"),
        _ => return Err(Failure::runtime("bench: lockstep runs K = 2 or K = 4")),
    };
    // Null-controller logs stay constant until the last step, which the monitor evaluates
    // itself: L "rises" there, which must not abort the run.
    let file = dir.join("scenario.toml");
    std::fs::write(&file, text).map_err(|e| lbcs::error::io_failure("write", &file, e))?;
    Ok(file)
}

/// Individuals per swarm in the K-swarm scenario of the null-controller runs.
pub(crate) fn null_controller_individuals(dir: &Path, swarms: usize) -> Result<usize, Failure> {
    let file = null_controller_scenario(dir, swarms)?;
    let r = lbcs::scenario::load(Some(&file), &lbcs::scenario::Overrides::default())?;
    Ok(r.start.first().map_or(0, |s| s.len()))
}

/// `lbcs-world run` of `scenario` with the null controller in every agent it spawns, which
/// write their round times to `dir/agent-{k}.laps`; the run directory is `dir/run`. The
/// placement is always named: the null controller has no work, and `auto` would pack.
pub(crate) fn null_controller_run(
    run_id: &str,
    scenario: &Path,
    t_end: f64,
    placement: Placement,
    dir: &Path,
) -> Result<Command, Failure> {
    let mut cmd = world()?;
    cmd.arg("run").arg(scenario);
    let laps = dir.join("agent-{k}.laps");
    cmd.args(["--run-id", run_id, "--json", "-q", "--t-end"])
        .arg(t_end.to_string())
        .arg("--out")
        .arg(dir.join("run"))
        .args(["--placement", &placement.name()])
        .arg("--agent-arg=--null-controller")
        // The null controller's headers claim nothing the positions give (S = 0, no
        // minima): a checking monitor would report every step.
        .arg("--monitor-arg=--trust-agents")
        .arg(format!("--agent-arg=--round-times={}", laps.display()));
    Ok(cmd)
}

/// The round times of a finished null-controller run in `dir`, all agents in one histogram.
pub(crate) fn null_controller_result(
    dir: &Path,
    swarms: usize,
    pinned: bool,
    doorbells: bool,
) -> Result<Lockstep, Failure> {
    let summary = read_summary(&dir.join("run"))?;
    let mut rec = Recorder::new();
    for k in 0..swarms {
        let f = dir.join(format!("agent-{k}.laps"));
        record_agent_file(&mut rec, &f).map_err(Failure::runtime)?;
    }
    Ok(Lockstep {
        swarms,
        pinned,
        doorbells,
        window: 16,
        rounds: summary.rounds,
        latency: rec
            .summary()
            .ok_or_else(|| Failure::runtime("bench: the null-controller run had no rounds"))?,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelSpeed {
    pub individuals: usize,
    pub steps: u64,
    /// Steps per second of `run` (the default placement) while it integrates: rounds of the
    /// slowest agent, first round (start-up skew) excluded.
    pub run_steps_per_s: f64,
    /// The placement `run` chose (`meta.json`): `pack` or `scheduler`.
    pub run_placement: String,
    /// The same with `run --pin`, the faster of its two runs (one before and one after the
    /// unpinned run), as the reference's.
    pub run_pinned_steps_per_s: f64,
    /// Both `run --pin` runs.
    pub run_pinned_runs_steps_per_s: Vec<f64>,
    /// Both runs with default flags, in order (the faster is `run_steps_per_s`).
    pub run_runs_steps_per_s: Vec<f64>,
    /// The agents' rounds in the `run --pin` that counts.
    pub run_pinned_agents: Vec<AgentRounds>,
    /// `lbcs-world run` from spawn to exit (start-up, joining, plots included).
    pub run_wall_s: f64,
    /// Steps per second of `reference` (its own `wall_s`: the integration and its logs), the
    /// faster of its two runs, one before and one after the runs.
    pub reference_steps_per_s: f64,
    /// Both reference runs, before and after.
    pub reference_runs_steps_per_s: Vec<f64>,
    /// The counted reference's time per round (an rk4 stage) and swarm: what an agent's own
    /// work in a round takes at the reference's speed, both swarms having N/2 individuals.
    pub reference_round_ms_per_swarm: f64,
    pub reference_wall_s: f64,
    pub ratio: f64,
    pub ratio_pinned: f64,
    /// CPUs the process trees got on average (CPU time over wall time): a run can only be
    /// faster than the reference when the machine gives it more than one.
    pub reference_cores: f64,
    pub run_cores: f64,
    /// The runs ended in the same state, bit for bit (`L_final` and the step count).
    pub identical: bool,
    /// This machine's two-process ceiling (see `two_process_ceiling`), for N ≥ 2,048, where
    /// the model's work outweighs the exchange; and `ratio` against it.
    pub two_process_ceiling: Option<f64>,
    pub ratio_of_ceiling: Option<f64>,
    /// The ceiling came out beyond its bounds in every try (see [`implausible`]): a
    /// neighbour slowed some of its references, and the ratio against it is no result.
    pub ceiling_implausible: bool,
}

/// Two swarms of N/2 in boxes sized for a sparse start, heading for each other's side. The
/// attraction grows with the box (T and the cohesion term with its size squared), so the
/// controller gains shrink with it to keep a step's motion small: the paper's gains at the
/// paper's box of 15, and no collisions however large N is.
pub(crate) fn two_swarms_scenario(individuals: usize, steps: u64) -> String {
    model_scenario(individuals, steps, 2)
}

/// [`two_swarms_scenario`] with its first `swarms` swarms only (1 or 2): one swarm of N/2 is
/// the work of one agent's own pairs, alone.
fn model_scenario(individuals: usize, steps: u64, swarms: usize) -> String {
    let half = individuals / 2;
    let side = (35.0 * half as f64).sqrt().ceil().max(15.0);
    let gap = 10.0;
    let gain = 1e-3 * (15.0 / side).powi(3);
    let ty = 2.0 * side;
    let swarm = |name: &str, target_x: f64, box_x: f64| {
        format!(
            "[[swarm]]\nname = \"{name}\"\ncount = {half}\n\
             target = {{ center = [{target_x}, {ty}], radius = 0.5 }}\n\
             start = {{ box = [[{box_x}, 0.0], [{}, {side}]], min_separation = 3.0 }}\n\
             gains = {{ mu = {gain:e}, phi = {gain:e} }}\n",
            box_x + side
        )
    };
    let tables = [
        swarm("red", 1.5 * side + gap, 0.0),
        swarm("blue", 0.5 * side, side + gap),
    ];
    format!(
        "name = \"bench-{individuals}\"\nseed = 7\n\
         [time]\nt_end = {t_end}\ndt = 0.05\nintegrator = \"rk4\"\n\
         [monitor]\ntrajectory_every = 20\non_violation = \"continue\"\nsnapshots = [0.0]\n{}",
        tables[..swarms].concat(),
        t_end = steps as f64 * 0.05,
    )
}

/// This machine's own ceiling for two processes of the model at once: the steps per second
/// of two `reference`s of one swarm of N/2 each, started together, summed (the faster of two
/// such pairs), against one alone (the faster of one before and one after). It is what two
/// processes get from two cores that share caches, memory and a power budget: the most a
/// `run` of two swarms (two agents) could reach against `reference` of both in one process.
///
/// A ceiling out of its bounds (see [`implausible`]) is measured again, up to
/// [`CEILING_TRIES`] times; the last one counts.
fn two_process_ceiling(
    individuals: usize,
    steps: u64,
    dir: &Path,
    run_ratio: f64,
) -> Result<f64, Failure> {
    let mut ceiling = ceiling_once(individuals, steps, dir)?;
    for _ in 1..CEILING_TRIES {
        if !implausible(ceiling, run_ratio) {
            break;
        }
        ceiling = ceiling_once(individuals, steps, dir)?;
    }
    Ok(ceiling)
}

/// Measurements of the ceiling before one within its bounds is given up on.
const CEILING_TRIES: usize = 3;

/// Whether `ceiling` is beyond what it can be: more than two processes get from this
/// machine's CPUs (the references alone were slowed: on this VM a neighbour once gave 2.14×),
/// or less than the `run_ratio` that `run` reached against `reference` (the references
/// together were: once 1.72× against a `run` of 1.77×).
fn implausible(ceiling: f64, run_ratio: f64) -> bool {
    let cpus = std::thread::available_parallelism().map_or(1, usize::from);
    ceiling > cpus.min(2) as f64 || ceiling < run_ratio
}

fn ceiling_once(individuals: usize, steps: u64, dir: &Path) -> Result<f64, Failure> {
    let file = dir.join("one-swarm.toml");
    std::fs::write(&file, model_scenario(individuals, steps, 1))
        .map_err(|e| lbcs::error::io_failure("write", &file, e))?;
    let start = |name: &str| {
        let mut cmd = world()?;
        cmd.args(["reference", "--json", "-q"])
            .arg(&file)
            .arg("--out")
            .arg(dir.join(name));
        cmd.spawn()
            .map_err(|e| Failure::runtime(format!("bench: cannot start a reference: {e}")))
    };
    let rate = |name: &str, mut child: std::process::Child| {
        let status = child
            .wait()
            .map_err(|e| Failure::runtime(format!("bench: a reference was lost: {e}")))?;
        if !matches!(status.code(), Some(0 | 1)) {
            return Err(Failure::runtime(format!(
                "bench: a reference ended {status}"
            )));
        }
        let summary = read_summary(&dir.join(name))?;
        Ok::<_, Failure>(summary.steps as f64 / summary.wall_s)
    };
    // Both sides best of two: a single pair once read 0.98× on a machine where `run` then
    // reached 1.50×, a ceiling below what it bounds.
    let together = |n: u32| {
        let names = [format!("together-{n}-a"), format!("together-{n}-b")];
        let (a, b) = (start(&names[0])?, start(&names[1])?);
        Ok::<_, Failure>(rate(&names[0], a)? + rate(&names[1], b)?)
    };
    let before = rate("alone-before", start("alone-before")?)?;
    let together = together(1)?.max(together(2)?);
    let after = rate("alone-after", start("alone-after")?)?;
    Ok(together / before.max(after))
}

pub fn model_speed(
    run_id: &str,
    individuals: usize,
    steps: u64,
    scratch: &Path,
) -> Result<ModelSpeed, Failure> {
    let dir = scratch.join(run_id);
    std::fs::create_dir_all(&dir).map_err(|e| lbcs::error::io_failure("create", &dir, e))?;
    let file = dir.join("scenario.toml");
    std::fs::write(&file, two_swarms_scenario(individuals, steps))
        .map_err(|e| lbcs::error::io_failure("write", &file, e))?;

    // The reference runs before and after the two runs and the faster of the two counts: on a
    // machine whose speed drifts from one minute to the next, one reference on one side of
    // the runs would move the ratio with the drift; the faster one keeps it conservative.
    let reference = |name: &str| {
        let out = dir.join(name);
        let mut cmd = world()?;
        cmd.args(["reference", "--json", "-q"])
            .arg(&file)
            .arg("--out")
            .arg(&out);
        let (t0, cpu0) = (Instant::now(), children_cpu_s());
        finish(cmd, &format!("the reference at N = {individuals}"))?;
        let wall_s = t0.elapsed().as_secs_f64();
        let cores = (children_cpu_s() - cpu0) / wall_s;
        let summary = read_summary(&out)?;
        if summary.wall_s <= 0.0 {
            return Err(Failure::runtime(format!(
                "bench: the reference at N = {individuals} took no measurable time"
            )));
        }
        Ok::<_, Failure>((summary, wall_s, cores))
    };
    let before = reference("reference-before")?;
    // `run` with default flags and `run --pin` twice each, in the order A B B A, the faster of
    // each counting: a best of two on both sides of every ratio. (`run` once against a best of
    // two references and a best-of-two ceiling put a single slow minute on one side only: at
    // 2 × 2,048 one bench read 63 % of the ceiling where the pinned runs of the same bench,
    // and three other benches' runs, read 80–98 %.)
    let pinned_first = timed_run(run_id, &file, &dir, true)?;
    let (t0, cpu0) = (Instant::now(), children_cpu_s());
    let unpinned_first = timed_run(run_id, &file, &dir, false)?;
    let run_placement = read_placement(&dir.join("run"))?;
    let run_cores = (children_cpu_s() - cpu0) / t0.elapsed().as_secs_f64();
    let unpinned_second = timed_run(run_id, &file, &dir, false)?;
    let pinned_second = timed_run(run_id, &file, &dir, true)?;
    let after = reference("reference-after")?;
    let faster = |a: TimedRun, b: TimedRun| if b.steps_per_s > a.steps_per_s { b } else { a };
    let run_runs_steps_per_s = vec![unpinned_first.steps_per_s, unpinned_second.steps_per_s];
    let pinned_runs_steps_per_s = vec![pinned_first.steps_per_s, pinned_second.steps_per_s];
    let identical = [&after.0, &unpinned_first.summary, &unpinned_second.summary]
        .into_iter()
        .chain([&pinned_first.summary, &pinned_second.summary])
        .all(|s| s.steps == before.0.steps && s.l_final.to_bits() == before.0.l_final.to_bits());
    let unpinned = faster(unpinned_first, unpinned_second);
    let pinned = faster(pinned_first, pinned_second);
    let steps_per_s = |s: &Summary| s.steps as f64 / s.wall_s;
    let reference_runs_steps_per_s = vec![steps_per_s(&before.0), steps_per_s(&after.0)];
    let (ref_summary, reference_wall_s, reference_cores) =
        if reference_runs_steps_per_s[1] > reference_runs_steps_per_s[0] {
            after
        } else {
            before
        };
    let reference_steps_per_s = steps_per_s(&ref_summary);
    let ratio = unpinned.steps_per_s / reference_steps_per_s;
    // Twice the steps: one swarm's step is half the work of two.
    let ceiling = (individuals >= 2_048)
        .then(|| two_process_ceiling(individuals, 2 * steps, &dir, ratio))
        .transpose()?;
    let _ = std::fs::remove_dir_all(&dir);
    let rounds_per_step = lbcs::integrate::rounds_per_step(lbcs::integrate::Integrator::Rk4);
    Ok(ModelSpeed {
        individuals,
        steps,
        run_steps_per_s: unpinned.steps_per_s,
        run_placement,
        run_pinned_steps_per_s: pinned.steps_per_s,
        run_pinned_runs_steps_per_s: pinned_runs_steps_per_s,
        run_runs_steps_per_s,
        run_pinned_agents: pinned.agents,
        run_wall_s: unpinned.wall_s,
        reference_steps_per_s,
        reference_round_ms_per_swarm: 1e3 / reference_steps_per_s / rounds_per_step as f64 / 2.0,
        reference_wall_s,
        ratio,
        two_process_ceiling: ceiling,
        ratio_of_ceiling: ceiling.map(|c| ratio / c),
        ceiling_implausible: ceiling.is_some_and(|c| implausible(c, ratio)),
        ratio_pinned: pinned.steps_per_s / reference_steps_per_s,
        reference_cores,
        run_cores,
        reference_runs_steps_per_s,
        identical,
    })
}

/// One agent's rounds in a run of the full model, the first (start-up skew) excluded, as
/// means: the lap and its two parts, the agent's own work (evaluating its swarm,
/// integrating, publishing) and its waits for the horizon and the peers' states. The agents
/// of the bench's scenario have the same number of individuals, so their work is the same
/// number of pairs: an agent whose work takes longer ran on a slower CPU.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AgentRounds {
    pub rounds: usize,
    pub round_ms: f64,
    pub work_ms: f64,
    pub wait_ms: f64,
}

/// One timed `lbcs-world run` of the full model.
struct TimedRun {
    /// Steps per second while integrating, from the slower agent's laps.
    steps_per_s: f64,
    wall_s: f64,
    summary: Summary,
    agents: Vec<AgentRounds>,
}

/// One `lbcs-world run` of `file`: its steps per second while integrating (from the slower
/// agent's round times, the first excluded), its wall time, its summary and its agents'
/// rounds.
fn timed_run(run_id: &str, file: &Path, dir: &Path, pinned: bool) -> Result<TimedRun, Failure> {
    let laps = dir.join("agent-{k}.laps");
    let out = dir.join(if pinned { "run-pinned" } else { "run" });
    let mut run = world()?;
    run.args(["run", "--json", "-q", "--run-id", run_id])
        .arg(file)
        .arg("--out")
        .arg(&out)
        .arg(format!("--agent-arg=--round-times={}", laps.display()));
    if pinned {
        run.arg("--pin");
    }
    let t0 = Instant::now();
    finish(run, "a run of the full model")?;
    let wall_s = t0.elapsed().as_secs_f64();
    let summary = read_summary(&out)?;
    let mut agents = Vec::new();
    let mut slowest = (0u64, 0usize);
    for k in 0..2 {
        let f = dir.join(format!("agent-{k}.laps"));
        let laps = read_agent_laps(&f).map_err(Failure::runtime)?;
        let laps = laps.get(1..).unwrap_or_default();
        let busy: u64 = laps.iter().map(|l| l.ns).sum();
        if busy >= slowest.0 {
            slowest = (busy, laps.len());
        }
        let mean_ms = |ns: u64| ns as f64 * 1e-6 / laps.len().max(1) as f64;
        agents.push(AgentRounds {
            rounds: laps.len(),
            round_ms: mean_ms(busy),
            work_ms: mean_ms(laps.iter().map(|l| l.work_ns()).sum()),
            wait_ms: mean_ms(laps.iter().map(|l| l.waited_ns).sum()),
        });
    }
    let (busy, rounds) = slowest;
    if busy == 0 {
        return Err(Failure::runtime("bench: a run took no measurable time"));
    }
    let per_step = lbcs::integrate::rounds_per_step(lbcs::integrate::Integrator::Rk4) as f64;
    Ok(TimedRun {
        steps_per_s: rounds as f64 / per_step / (busy as f64 * 1e-9),
        wall_s,
        summary,
        agents,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct EndToEnd {
    /// Wall time of each `lbcs-world run` of the paper scenario, spawn to exit, with the
    /// default placement (`auto`, which packs the paper's agents onto one CPU).
    pub runs_s: Vec<f64>,
    pub median_s: f64,
    /// The same with `--placement scheduler`, for comparison.
    pub scheduler_runs_s: Vec<f64>,
    pub scheduler_median_s: f64,
    /// The default placement with `--trace` (every process's timeline in `trace.json`).
    pub traced_runs_s: Vec<f64>,
    pub traced_median_s: f64,
    /// The default placement with a monitor that believes the agents' headers instead of
    /// checking them (`--trust-agents`): the price of the checks.
    pub trusting_runs_s: Vec<f64>,
    pub trusting_median_s: f64,
}

pub fn paper_end_to_end(run_ids: &[String], scratch: &Path) -> Result<EndToEnd, Failure> {
    let timed = |id: &str, flags: &[&str], tag: &str| {
        let dir = scratch.join(format!("{id}{tag}"));
        let mut cmd = world()?;
        cmd.args(["run", "--json", "-q", "--run-id", id])
            .arg("--out")
            .arg(&dir)
            .args(flags);
        let t0 = Instant::now();
        finish(cmd, "the paper run")?;
        let took = t0.elapsed().as_secs_f64();
        let verdict = read_summary(&dir)?.verdict;
        let _ = std::fs::remove_dir_all(&dir);
        if verdict != lbcs::rundir::Verdict::Ok {
            return Err(Failure::runtime(format!(
                "bench: the paper run ended {verdict:?}, not ok"
            )));
        }
        Ok::<_, Failure>(took)
    };
    let scheduler = Placement::Scheduler.name();
    let variants: [(&[&str], &str); 4] = [
        (&[], ""),
        (&["--placement", &scheduler], "-scheduler"),
        (&["--trace"], "-traced"),
        (&["--monitor-arg=--trust-agents"], "-trusting"),
    ];
    // The variants take turns, so that a machine that drifts (another load, a cache, the
    // disk writing back a trace) weighs on each alike.
    let mut took: [Vec<f64>; 4] = Default::default();
    for id in run_ids {
        for ((flags, tag), runs) in variants.iter().zip(took.iter_mut()) {
            runs.push(timed(id, flags, tag)?);
        }
    }
    let [runs_s, scheduler_runs_s, traced_runs_s, trusting_runs_s] = took;
    Ok(EndToEnd {
        median_s: median(&runs_s),
        scheduler_median_s: median(&scheduler_runs_s),
        traced_median_s: median(&traced_runs_s),
        trusting_median_s: median(&trusting_runs_s),
        runs_s,
        scheduler_runs_s,
        traced_runs_s,
        trusting_runs_s,
    })
}

fn median(v: &[f64]) -> f64 {
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[sorted.len() / 2]
}
