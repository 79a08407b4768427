//! Measurements that run the real binaries: (b) the lockstep round with the null controller,
//! (d) steps per second of the full model, `run` against `reference`, and (e) the paper
//! scenario end to end.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use lbcs::error::Failure;
use lbcs::rundir::Summary;
use serde::Serialize;

use super::stats::{Latency, Recorder, record_file};

const FOUR_SWARMS: &str = include_str!("../../../scenarios/four-swarms.toml");

fn world() -> Result<Command, Failure> {
    let exe = std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("bench: cannot find lbcs-world itself: {e}")))?;
    let mut c = Command::new(exe);
    c.stdin(Stdio::null()).stdout(Stdio::null());
    Ok(c)
}

/// Runs a world command to its end; exit 1 (a failed verdict) is expected of null-controller
/// runs, whose swarms never move to their targets.
fn finish(mut cmd: Command, what: &str) -> Result<(), Failure> {
    let status = cmd
        .status()
        .map_err(|e| Failure::runtime(format!("bench: cannot start {what}: {e}")))?;
    match status.code() {
        Some(0 | 1) => Ok(()),
        _ => Err(Failure::runtime(format!("bench: {what} {status}"))),
    }
}

/// CPU seconds (user + system) of every finished child and their reaped descendants.
fn children_cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct it is given; zeroed is a valid rusage.
    let ru = unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru);
        ru
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(ru.ru_utime) + s(ru.ru_stime)
}

fn read_summary(dir: &Path) -> Result<Summary, Failure> {
    let p = dir.join("summary.json");
    let text = std::fs::read_to_string(&p).map_err(|e| lbcs::error::io_failure("read", &p, e))?;
    serde_json::from_str(&text)
        .map_err(|e| Failure::runtime(format!("bench: `{}` is no summary: {e}", p.display())))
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
) -> Result<Lockstep, Failure> {
    let dir = scratch.join(run_id);
    let file = null_controller_scenario(&dir, swarms)?;
    let mut cmd = null_controller_run(run_id, &file, t_end, &dir)?;
    if pinned {
        cmd.arg("--pin");
    }
    if !doorbells {
        cmd.arg("--no-doorbells");
    }
    finish(cmd, &format!("the K = {swarms} null-controller run"))?;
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
/// write their round times to `dir/agent-{k}.laps`; the run directory is `dir/run`.
pub(crate) fn null_controller_run(
    run_id: &str,
    scenario: &Path,
    t_end: f64,
    dir: &Path,
) -> Result<Command, Failure> {
    let mut cmd = world()?;
    cmd.arg("run").arg(scenario);
    let laps = dir.join("agent-{k}.laps");
    cmd.args(["--run-id", run_id, "--json", "-q", "--t-end"])
        .arg(t_end.to_string())
        .arg("--out")
        .arg(dir.join("run"))
        .arg("--agent-arg=--null-controller")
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
        record_file(&mut rec, &f).map_err(Failure::runtime)?;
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
    /// Steps per second of `run` while it integrates: rounds of the slowest agent, first
    /// round (start-up skew) excluded.
    pub run_steps_per_s: f64,
    /// The same with `run --pin`, the faster of its two runs (one before and one after the
    /// unpinned run), as the reference's.
    pub run_pinned_steps_per_s: f64,
    /// Both `run --pin` runs.
    pub run_pinned_runs_steps_per_s: Vec<f64>,
    /// `lbcs-world run` from spawn to exit (start-up, joining, plots included).
    pub run_wall_s: f64,
    /// Steps per second of `reference` (its own `wall_s`: the integration and its logs), the
    /// faster of its two runs, one before and one after the runs.
    pub reference_steps_per_s: f64,
    /// Both reference runs, before and after.
    pub reference_runs_steps_per_s: Vec<f64>,
    pub reference_wall_s: f64,
    pub ratio: f64,
    pub ratio_pinned: f64,
    /// CPUs the process trees got on average (CPU time over wall time): a run can only be
    /// faster than the reference when the machine gives it more than one.
    pub reference_cores: f64,
    pub run_cores: f64,
    /// The runs ended in the same state, bit for bit (`L_final` and the step count).
    pub identical: bool,
}

/// Two swarms of N/2 in boxes sized for a sparse start, heading for each other's side. The
/// attraction grows with the box (T and the cohesion term with its size squared), so the
/// controller gains shrink with it to keep a step's motion small: the paper's gains at the
/// paper's box of 15, and no collisions however large N is.
fn scenario(individuals: usize, steps: u64) -> String {
    let half = individuals / 2;
    let side = (35.0 * half as f64).sqrt().ceil().max(15.0);
    let gap = 10.0;
    let gain = 1e-3 * (15.0 / side).powi(3);
    format!(
        "name = \"bench-{individuals}\"\nseed = 7\n\
         [time]\nt_end = {t_end}\ndt = 0.05\nintegrator = \"rk4\"\n\
         [monitor]\ntrajectory_every = 20\non_violation = \"continue\"\nsnapshots = [0.0]\n\
         [[swarm]]\nname = \"red\"\ncount = {half}\n\
         target = {{ center = [{tx0}, {ty}], radius = 0.5 }}\n\
         start = {{ box = [[0.0, 0.0], [{side}, {side}]], min_separation = 3.0 }}\n\
         gains = {{ mu = {gain:e}, phi = {gain:e} }}\n\
         [[swarm]]\nname = \"blue\"\ncount = {half}\n\
         target = {{ center = [{tx1}, {ty}], radius = 0.5 }}\n\
         start = {{ box = [[{b0}, 0.0], [{b1}, {side}]], min_separation = 3.0 }}\n\
         gains = {{ mu = {gain:e}, phi = {gain:e} }}\n",
        t_end = steps as f64 * 0.05,
        tx0 = 1.5 * side + gap,
        tx1 = 0.5 * side,
        ty = 2.0 * side,
        b0 = side + gap,
        b1 = 2.0 * side + gap,
    )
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
    std::fs::write(&file, scenario(individuals, steps))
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
    // `run --pin`, the target's, also twice around the unpinned run, the faster counting:
    // a best of two on both sides of the ratio.
    let (pinned_first, _, pinned_first_summary) = timed_run(run_id, &file, &dir, true)?;
    let (t0, cpu0) = (Instant::now(), children_cpu_s());
    let (run_steps_per_s, run_wall_s, run_summary) = timed_run(run_id, &file, &dir, false)?;
    let run_cores = (children_cpu_s() - cpu0) / t0.elapsed().as_secs_f64();
    let (pinned_second, _, pinned_summary) = timed_run(run_id, &file, &dir, true)?;
    let after = reference("reference-after")?;
    let pinned_steps_per_s = pinned_first.max(pinned_second);
    let _ = std::fs::remove_dir_all(&dir);
    let steps_per_s = |s: &Summary| s.steps as f64 / s.wall_s;
    let reference_runs_steps_per_s = vec![steps_per_s(&before.0), steps_per_s(&after.0)];
    // Every run ends in the first reference's state, bit for bit.
    let same = |s: &Summary| {
        s.steps == before.0.steps && s.l_final.to_bits() == before.0.l_final.to_bits()
    };
    let identical = [
        &after.0,
        &run_summary,
        &pinned_first_summary,
        &pinned_summary,
    ]
    .into_iter()
    .all(same);
    let (ref_summary, reference_wall_s, reference_cores) =
        if reference_runs_steps_per_s[1] > reference_runs_steps_per_s[0] {
            after
        } else {
            before
        };
    let reference_steps_per_s = steps_per_s(&ref_summary);
    Ok(ModelSpeed {
        individuals,
        steps,
        run_steps_per_s,
        run_pinned_steps_per_s: pinned_steps_per_s,
        run_pinned_runs_steps_per_s: vec![pinned_first, pinned_second],
        run_wall_s,
        reference_steps_per_s,
        reference_wall_s,
        ratio: run_steps_per_s / reference_steps_per_s,
        ratio_pinned: pinned_steps_per_s / reference_steps_per_s,
        reference_cores,
        run_cores,
        reference_runs_steps_per_s,
        identical,
    })
}

/// One `lbcs-world run` of `file`: its steps per second while integrating (from the slower
/// agent's round times, the first excluded), its wall time and its summary.
fn timed_run(
    run_id: &str,
    file: &Path,
    dir: &Path,
    pinned: bool,
) -> Result<(f64, f64, Summary), Failure> {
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
    let mut slowest = 0u64;
    let mut rounds = 0usize;
    for k in 0..2 {
        let f = dir.join(format!("agent-{k}.laps"));
        let text =
            std::fs::read_to_string(&f).map_err(|e| lbcs::error::io_failure("read", &f, e))?;
        let laps: Vec<u64> = text.lines().filter_map(|l| l.parse().ok()).collect();
        let busy: u64 = laps.iter().skip(1).sum();
        if busy >= slowest {
            slowest = busy;
            rounds = laps.len().saturating_sub(1);
        }
    }
    if slowest == 0 {
        return Err(Failure::runtime("bench: a run took no measurable time"));
    }
    let per_step = lbcs::integrate::rounds_per_step(lbcs::scenario::Integrator::Rk4) as f64;
    Ok((
        rounds as f64 / per_step / (slowest as f64 * 1e-9),
        wall_s,
        summary,
    ))
}

#[derive(Debug, Clone, Serialize)]
pub struct EndToEnd {
    /// Wall time of each `lbcs-world run` of the paper scenario, spawn to exit.
    pub runs_s: Vec<f64>,
    pub median_s: f64,
}

pub fn paper_end_to_end(run_ids: &[String], scratch: &Path) -> Result<EndToEnd, Failure> {
    let mut runs_s = Vec::new();
    for id in run_ids {
        let dir = scratch.join(id);
        let mut cmd = world()?;
        cmd.args(["run", "--json", "-q", "--run-id", id])
            .arg("--out")
            .arg(&dir);
        let t0 = Instant::now();
        finish(cmd, "the paper run")?;
        runs_s.push(t0.elapsed().as_secs_f64());
        let verdict = read_summary(&dir)?.verdict;
        let _ = std::fs::remove_dir_all(&dir);
        if verdict != lbcs::rundir::Verdict::Ok {
            return Err(Failure::runtime(format!(
                "bench: the paper run ended {verdict:?}, not ok"
            )));
        }
    }
    let mut sorted = runs_s.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(EndToEnd {
        median_s: sorted[sorted.len() / 2],
        runs_s,
    })
}
