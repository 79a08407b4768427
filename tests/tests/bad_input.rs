//! Bad input (DESIGN §4): a corpus of broken scenario files and command lines, each run through
//! the real `lbcs-world`. For every case: exit code exactly 2, nothing on stdout, one message on
//! stderr that starts with `error:`, names the field (and for a file the line and column, where
//! they can be known), and holds no panic or backtrace, within a deadline (so that a start box
//! that is too small fails fast instead of looping).
//!
//! Every file case is a small edit of [`BASE`], a valid scenario (checked by a positive control),
//! so that each case breaks exactly one thing and its line numbers are those of `BASE`.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use lbcs_tests::{Scratch, world};

/// A valid scenario: two swarms, one with explicit positions, one sampled from a box; 20 steps.
/// Line numbers in the expectations below refer to this text (1-based).
const BASE: &str = r#"name = "bad-input"
seed = 7

[time]
t_end = 1.0
dt = 0.05
integrator = "rk4"

[[swarm]]
name = "red"
count = 2
radius = 0.5
target = { center = [20.0, 20.0], radius = 0.5 }
start = { positions = [[0.0, 0.0], [3.0, 0.0]] }
gains = { alpha = 50.0, beta = 10.0, gamma = 0.1, lambda = 10.0, eta = 10.0, mu = 0.001, phi = 0.001 }

[[swarm]]
name = "blue"
count = 2
radius = 0.5
target = { center = [0.0, 20.0], radius = 0.5 }
start = { box = [[20.0, 0.0], [30.0, 10.0]], min_separation = 3.0 }

[monitor]
trajectory_every = 20
"#;

/// Lines of [`BASE`] the cases refer to.
const BLUE_HEADER_LINE: usize = 17;
const BASE_LINES: usize = 25;

/// The longest a bad input may take to be rejected.
const DEADLINE: Duration = Duration::from_secs(20);

/// `BASE` with the first occurrence of `from` replaced by `to`. Panics if `from` is not in the
/// text, so that a typo in the table cannot quietly test the valid base instead.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert!(
        text.contains(from),
        "case table: `{from}` is not in the scenario text"
    );
    text.replacen(from, to, 1)
}

/// `BASE` with several edits applied in turn.
fn edits(pairs: &[(&str, &str)]) -> String {
    pairs
        .iter()
        .fold(BASE.to_string(), |text, (from, to)| edit(&text, from, to))
}

/// `BASE` with `extra` appended (its first line is line `BASE_LINES + 1`).
fn append(extra: &str) -> String {
    format!("{BASE}{extra}")
}

/// How a case runs `lbcs-world`.
#[derive(Debug)]
enum Run {
    /// `lbcs-world check FILE`, FILE holding this text.
    Check(String),
    /// `lbcs-world eval FILE`.
    Eval(String),
    /// `lbcs-world reference [FILE] --out DIR ARGS...`; without text, the embedded scenario.
    Reference(Option<String>, &'static [&'static str]),
    /// `lbcs-world check PATH` for a path that is not a readable scenario file.
    CheckPath(BadPath),
}

#[derive(Debug, Clone, Copy)]
enum BadPath {
    Missing,
    Directory,
    NotUtf8,
    NoPermission,
}

#[derive(Debug)]
struct Case {
    name: &'static str,
    run: Run,
    /// Substrings stderr must contain (the field, line and column, what is wrong).
    expect: Vec<String>,
}

fn case(name: &'static str, run: Run, expect: &[&str]) -> Case {
    Case {
        name,
        run,
        expect: expect.iter().map(|s| s.to_string()).collect(),
    }
}

fn check(text: impl Into<String>) -> Run {
    Run::Check(text.into())
}

fn fault(at_step: u64, target: &str, action: &str) -> String {
    format!("\n[[fault]]\nat_step = {at_step}\ntarget = \"{target}\"\naction = \"{action}\"\n")
}

/// The corpus. Expected line and column numbers were worked out from `BASE` by hand.
#[rustfmt::skip]
fn cases() -> Vec<Case> {
    let fault_line = BASE_LINES + 2; // `append(fault(..))` starts with a blank line
    let f_header = format!("line {fault_line}, column 1");
    let f_step = format!("line {}, column 11", fault_line + 1);
    let f_target = format!("line {}, column 10", fault_line + 2);
    let blue_header = format!("line {BLUE_HEADER_LINE}, column 1");
    let no_swarm = "name = \"no-swarm\"\n\n[time]\nt_end = 1.0\ndt = 0.05\n";
    let blue_explicit = |positions: &str| {
        edit(
            BASE,
            "start = { box = [[20.0, 0.0], [30.0, 10.0]], min_separation = 3.0 }",
            &format!("start = {{ positions = {positions} }}"),
        )
    };
    vec![
        // --- The file itself --------------------------------------------------------------
        case("nonexistent_file", Run::CheckPath(BadPath::Missing), &["cannot read scenario file", "no-such-file.toml", "No such file"]),
        case("directory_as_file", Run::CheckPath(BadPath::Directory), &["cannot read scenario file", "a-directory", "directory"]),
        case("not_utf8", Run::CheckPath(BadPath::NotUtf8), &["not-utf8.toml", "line 2, column 1", "not UTF-8"]),
        case("unreadable_file", Run::CheckPath(BadPath::NoPermission), &["cannot read scenario file", "no-permission.toml", "ermission denied"]),
        case("toml_syntax_error", check(edit(BASE, "count = 2", "count = = 2")), &["line 11, column 9", "expected"]),
        case("duplicate_key", check(edit(BASE, "dt = 0.05\n", "dt = 0.05\ndt = 0.1\n")), &["line 7, column 1", "field `time.dt`", "twice"]),
        case("empty_file", check(""), &["field `swarm`", "no [[swarm]] table"]),
        // --- Unknown keys --------------------------------------------------------------------
        case("unknown_top_level_key", check(edit(BASE, "seed = 7", "sed = 7")), &["line 2, column 1", "field `sed`", "unknown field", "`seed`"]),
        case("unknown_time_key", check(edit(BASE, "dt = 0.05", "step = 0.05")), &["line 6, column 1", "field `time.step`", "unknown field"]),
        case("unknown_swarm_key", check(edit(BASE, "radius = 0.5\ntarget", "radios = 0.5\ntarget")), &["line 12, column 1", "field `swarm[0].radios`", "unknown field", "`radius`"]),
        case("unknown_gains_key", check(edit(BASE, "alpha = 50.0", "alpah = 50.0")), &["line 15, column 11", "field `swarm[0].gains.alpah`", "unknown field", "`alpha`"]),
        // --- Wrong types -------------------------------------------------------------------
        case("count_is_a_string", check(edit(BASE, "count = 2", "count = \"2\"")), &["line 11, column 9", "field `swarm[0].count`", "invalid type", "whole number"]),
        case("dt_is_a_string", check(edit(BASE, "dt = 0.05", "dt = \"0.05\"")), &["line 6, column 6", "field `time.dt`", "invalid type", "a number"]),
        case("negative_count", check(edit(BASE, "count = 2", "count = -2")), &["line 11, column 9", "field `swarm[0].count`", "-2"]),
        case("target_center_too_short", check(edit(BASE, "center = [20.0, 20.0]", "center = [20.0]")), &["line 13, column 21", "field `swarm[0].target.center`", "length 2"]),
        case("position_coordinate_is_a_string", check(edit(BASE, "[[0.0, 0.0], [3.0", "[[0.0, \"a\"], [3.0")), &["line 14, column 30", "field `swarm[0].start.positions[0][1]`", "invalid type"]),
        // --- Swarms ------------------------------------------------------------------------
        case("missing_swarm", check(no_swarm), &["field `swarm`", "no [[swarm]] table", "at least one swarm"]),
        case("missing_target", check(edit(BASE, "target = { center = [0.0, 20.0], radius = 0.5 }\n", "")), &[&blue_header, "field `swarm[1].target`", "missing"]),
        case("missing_count", check(edit(BASE, "count = 2\n", "")), &["line 9, column 1", "field `swarm[0].count`", "missing"]),
        case("count_zero", check(edit(BASE, "count = 2", "count = 0")), &["line 11, column 9", "field `swarm[0].count`", "at least 1"]),
        case("count_not_matching_positions", check(edit(BASE, "count = 2", "count = 3")), &["line 14, column 23", "field `swarm[0].start.positions`", "2 positions", "count = 3"]),
        case("nan_radius", check(edit(BASE, "radius = 0.5\ntarget", "radius = nan\ntarget")), &["line 12, column 10", "field `swarm[0].radius`", "NaN"]),
        case("negative_radius", check(edit(BASE, "radius = 0.5\ntarget", "radius = -0.5\ntarget")), &["line 12, column 10", "field `swarm[0].radius`", "-0.5", "> 0"]),
        case("infinite_target_radius", check(edit(BASE, "20.0], radius = 0.5", "20.0], radius = inf")), &["line 13, column 44", "field `swarm[0].target.radius`", "finite"]),
        case("duplicate_swarm_names", check(edit(BASE, "name = \"blue\"", "name = \"red\"")), &["line 18, column 8", "field `swarm[1].name`", "`red`", "swarm[0]"]),
        // --- Gains -------------------------------------------------------------------------
        case("negative_gain", check(edit(BASE, "beta = 10.0", "beta = -10.0")), &["line 15, column 32", "field `swarm[0].gains.beta`", "-10", "≥ 0"]),
        case("nan_gain", check(edit(BASE, "gamma = 0.1", "gamma = nan")), &["line 15, column 46", "field `swarm[0].gains.gamma`", "NaN"]),
        case("mu_zero", check(edit(BASE, "mu = 0.001", "mu = 0.0")), &["line 15, column 83", "field `swarm[0].gains.mu`", "> 0"]),
        case("phi_negative", check(edit(BASE, "phi = 0.001", "phi = -0.001")), &["line 15, column 96", "field `swarm[0].gains.phi`", "-0.001", "> 0"]),
        // --- Time --------------------------------------------------------------------------
        case("dt_zero", check(edit(BASE, "dt = 0.05", "dt = 0.0")), &["line 6, column 6", "field `time.dt`", "> 0"]),
        case("dt_negative", check(edit(BASE, "dt = 0.05", "dt = -0.05")), &["line 6, column 6", "field `time.dt`", "-0.05"]),
        case("t_end_zero", check(edit(BASE, "t_end = 1.0", "t_end = 0.0")), &["line 5, column 9", "field `time.t_end`", "> 0"]),
        case("t_end_negative", check(edit(BASE, "t_end = 1.0", "t_end = -1.0")), &["line 5, column 9", "field `time.t_end`", "-1"]),
        case("dt_larger_than_t_end", check(edit(BASE, "dt = 0.05", "dt = 2.0")), &["line 6, column 6", "field `time.dt`", "larger than t_end"]),
        case("t_end_not_a_multiple_of_dt", check(edit(BASE, "t_end = 1.0", "t_end = 1.01")), &["line 5, column 9", "field `time.t_end`", "whole number of steps", "use t_end = 1"]),
        case("unknown_integrator", check(edit(BASE, "\"rk4\"", "\"rk5\"")), &["line 7, column 14", "field `time.integrator`", "`rk5`", "euler", "dopri5"]),
        // --- Start configurations ----------------------------------------------------------
        case("overlap_within_a_swarm", check(edit(BASE, "[3.0, 0.0]]", "[0.6, 0.0]]")), &["line 14, column 36", "field `swarm[0].start.positions[1]`", "red[0]", "red[1]", "overlap", "gap of -0.4"]),
        case("overlap_between_swarms", check(blue_explicit("[[3.5, 0.0], [10.0, 0.0]]")), &["line 22, column 24", "field `swarm[1].start.positions[0]`", "red[1]", "blue[0]", "overlap", "gap of -0.5"]),
        case("touching_disks", check(edit(BASE, "[3.0, 0.0]]", "[1.0, 0.0]]")), &["field `swarm[0].start.positions[1]`", "red[0]", "red[1]", "touch", "gap of 0"]),
        case("start_inside_obstacle", check(append("\n[[obstacle]]\ncenter = [3.0, 1.0]\nradius = 1.0\n")), &["line 14, column 36", "field `swarm[0].start.positions[1]`", "red[1]", "obstacle[0]", "gap of -0.5"]),
        case("box_too_small_for_count", check(edit(BASE, "count = 2\nradius = 0.5\ntarget = { center = [0.0", "count = 50\nradius = 0.5\ntarget = { center = [0.0")), &["line 22, column 17", "field `swarm[1].start.box`", "too small", "count = 50", "min_separation = 3"]),
        case("box_too_crowded_to_sample", check(edit(BASE, "count = 2\nradius = 0.5\ntarget = { center = [0.0", "count = 20\nradius = 0.5\ntarget = { center = [0.0")), &["line 22, column 17", "field `swarm[1].start.box`", "too small", "count = 20"]),
        // The old sampler tested each draw against every earlier point and took minutes here.
        case("large_box_too_crowded_fails_fast", check(edits(&[("count = 2\nradius = 0.5\ntarget = { center = [0.0", "count = 100000\nradius = 0.5\ntarget = { center = [0.0"), ("[[20.0, 0.0], [30.0, 10.0]], min_separation = 3.0", "[[0.0, 100.0], [500.0, 600.0]], min_separation = 1.5")])), &["line 22, column 17", "field `swarm[1].start.box`", "too small", "count = 100000"]),
        case("min_separation_not_above_diameter", check(edit(BASE, "min_separation = 3.0", "min_separation = 1.0")), &["line 22, column 63", "field `swarm[1].start.min_separation`", "2 × radius"]),
        case("inverted_box", check(edit(BASE, "[[20.0, 0.0], [30.0, 10.0]]", "[[30.0, 0.0], [20.0, 10.0]]")), &["line 22, column 17", "field `swarm[1].start.box`", "empty"]),
        case("both_box_and_positions", check(edit(BASE, "min_separation = 3.0 }", "min_separation = 3.0, positions = [[20.0, 0.0], [25.0, 0.0]] }")), &["field `swarm[1].start.positions`", "line 22, column 80", "both"]),
        case("neither_box_nor_positions", check(edit(BASE, "start = { box = [[20.0, 0.0], [30.0, 10.0]], min_separation = 3.0 }", "start = {}")), &["line 22, column 9", "field `swarm[1].start`", "neither"]),
        // --- Faults, monitor, lockstep -----------------------------------------------------
        case("fault_unknown_target", check(append(&fault(5, "agent:green", "kill"))), &[&f_target, "field `fault[0].target`", "agent:green", "agent:red"]),
        case("fault_step_beyond_run", check(append(&fault(21, "agent:red", "kill"))), &[&f_step, "field `fault[0].at_step`", "21", "20 steps"]),
        case("stop_fault_without_duration", check(append(&fault(5, "agent:blue", "stop"))), &[&f_header, "field `fault[0].duration_ms`", "`stop`", "duration_ms"]),
        case("fault_unknown_action", check(append(&fault(5, "agent:red", "explode"))), &["field `fault[0].action`", "`explode`", "kill"]),
        case("window_zero", check(append("\n[lockstep]\nwindow = 0\n")), &["line 28, column 10", "field `lockstep.window`", "between 1 and"]),
        case("snapshot_beyond_t_end", check(edit(BASE, "trajectory_every = 20", "snapshots = [0, 0.5, 3]")), &["line 25, column 22", "field `monitor.snapshots[2]`", "outside the run"]),
        case("snapshots_empty", check(edit(BASE, "trajectory_every = 20", "snapshots = []")), &["line 25, column 13", "field `monitor.snapshots`", "1 to 12 times"]),
        case("trajectory_every_zero", check(edit(BASE, "trajectory_every = 20", "trajectory_every = 0")), &["line 25, column 20", "field `monitor.trajectory_every`", "at least 1"]),
        case("verify_every_zero", check(edit(BASE, "trajectory_every = 20", "verify_every = 0")), &["field `monitor.verify_every`", "at least 1", "leave it out"]),
        case("verify_every_negative", check(edit(BASE, "trajectory_every = 20", "verify_every = -3")), &["field `monitor.verify_every`"]),
        // --- coupling, pacing and links --------------------------------------------------
        case("latest_with_dopri5", check(edit(BASE, "integrator = \"rk4\"", "integrator = \"dopri5\"\ncoupling = \"latest\"")), &["field `time.coupling`", "dopri5", "rk4"]),
        case("coupling_unknown", check(edit(BASE, "integrator = \"rk4\"", "coupling = \"async\"")), &["field `time.coupling`", "`async`"]),
        case("rate_negative", check(edit(BASE, "integrator = \"rk4\"", "rate = -2.0")), &["field `time.rate`", ">= 0"]),
        case("rate_too_slow_for_stall", check(edit(BASE, "integrator = \"rk4\"", "rate = 0.01")), &["field `time.rate`", "stall_timeout_ms"]),
        case("link_unknown_swarm", check(append("\n[[link]]\nfrom = \"green\"\ndelay_ms = 5\n")), &["field `link[0].from`", "`green`", "red, blue"]),
        case("link_negative_delay", check(append("\n[[link]]\ndelay_ms = -5\n")), &["field `link[0].delay_ms`", "-5"]),
        case("link_negative_jitter", check(append("\n[[link]]\njitter_ms = -1\n")), &["field `link[0].jitter_ms`"]),
        case("link_loss_one", check(edit(&append("\n[[link]]\nloss = 1.0\n"), "integrator = \"rk4\"", "coupling = \"latest\"")), &["field `link[0].loss`", "[0, 1)"]),
        case("link_loss_in_lockstep", check(append("\n[[link]]\nloss = 0.01\n")), &["field `link[0].loss`", "lockstep", "latest"]),
        case("link_delay_beyond_stall", check(append("\n[[link]]\ndelay_ms = 1500\n")), &["field `link[0].delay_ms`", "stall_timeout_ms"]),
        case("link_unknown_key", check(append("\n[[link]]\nlatency_ms = 5\n")), &["field `link[0].latency_ms`"]),
        // --- `eval` reads the same file through the same checks ----------------------------
        case("eval_count_zero", Run::Eval(edit(BASE, "count = 2", "count = 0")), &["line 11, column 9", "field `swarm[0].count`"]),
        case("eval_unknown_gains_key", Run::Eval(edit(BASE, "alpha = 50.0", "alpah = 50.0")), &["line 15, column 11", "field `swarm[0].gains.alpah`"]),
        // --- Command-line flags (on the embedded paper scenario unless a file is given) ----
        case("flag_chaos_zero", Run::Reference(None, &["--chaos", "0"]), &["`--chaos`", "field `fault`", "out of range"]),
        case("flag_dt_negative", Run::Reference(None, &["--dt", "-1"]), &["`--dt`", "field `time.dt`", "-1"]),
        case("flag_dt_not_a_number", Run::Reference(None, &["--dt", "fast"]), &["--dt", "fast"]),
        case("flag_dt_not_dividing_t_end", Run::Reference(None, &["--dt", "0.3"]), &["`--dt`", "whole number of steps", "0.25"]),
        case("flag_t_end_zero", Run::Reference(None, &["--t-end", "0"]), &["`--t-end`", "field `time.t_end`", "> 0"]),
        case("flag_t_end_below_dt", Run::Reference(None, &["--t-end", "0.01"]), &["`--t-end`", "field `time.t_end`", "larger than t_end"]),
        case("flag_dt_above_file_t_end", Run::Reference(Some(BASE.to_string()), &["--dt", "2"]), &["`--dt`", "field `time.dt`", "larger than t_end = 1"]),
        case("flag_integrator_unknown", Run::Reference(None, &["--integrator", "rk5"]), &["`--integrator`", "field `time.integrator`", "`rk5`", "euler"]),
        case("flag_window_zero", Run::Reference(None, &["--window", "0"]), &["`--window`", "field `lockstep.window`"]),
        case("flag_restart_unknown", Run::Reference(None, &["--restart", "sometimes"]), &["`--restart`", "field `supervision.restart`", "`sometimes`", "on-failure"]),
        case("flag_fault_unknown_action", Run::Reference(None, &["--fault", "explode agent:red at_step=1"]), &["`--fault`", "`explode`", "kill"]),
        case("flag_fault_unknown_target", Run::Reference(None, &["--fault", "kill agent:green at_step=5"]), &["`--fault`", "field `fault[0].target`", "agent:green", "agent:blue"]),
        case("flag_fault_step_beyond_run", Run::Reference(None, &["--fault", "kill agent:red at_step=99999999"]), &["`--fault`", "field `fault[0].at_step`", "99999999", "16000 steps"]),
        case("flag_fault_without_step", Run::Reference(None, &["--fault", "kill agent:red"]), &["`--fault`", "at_step"]),
        case("flag_fault_both_step_and_round", Run::Reference(None, &["--fault", "kill agent:red at_step=5 at_round=9"]), &["`--fault`", "field `fault[0].at_round`", "both"]),
        case("flag_fault_round_for_agent_action", Run::Reference(None, &["--fault", "delay agent:red at_round=9 duration_ms=5"]), &["`--fault`", "field `fault[0].at_round`", "`delay`", "at_step"]),
        case("flag_fault_round_beyond_run", Run::Reference(None, &["--fault", "kill agent:red at_round=64001"]), &["`--fault`", "field `fault[0].at_round`", "64001", "64000 rounds"]),
        case("flag_fault_stop_without_duration", Run::Reference(None, &["--fault", "stop agent:red at_step=5"]), &["`--fault`", "field `fault[0].duration_ms`", "`stop`"]),
        case("flag_fault_beyond_file_run", Run::Reference(Some(BASE.to_string()), &["--fault", "kill agent:blue at_step=21"]), &["`--fault`", "field `fault[0].at_step`", "20 steps"]),
    ]
}

/// What one run of the binary left behind.
#[derive(Debug)]
struct Outcome {
    status: Option<ExitStatus>,
    stdout: String,
    stderr: String,
    elapsed: Duration,
}

/// Runs `cmd` with stdout and stderr captured; kills it after `deadline`.
fn run_with_deadline(mut cmd: Command, deadline: Duration) -> Outcome {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let start = Instant::now();
    let mut child: Child = cmd.spawn().expect("spawn lbcs-world");
    let pipe = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut r) = r {
                let _ = r.read_to_end(&mut buf);
            }
            String::from_utf8_lossy(&buf).into_owned()
        })
    };
    let out = pipe(
        child
            .stdout
            .take()
            .map(|s| Box::new(s) as Box<dyn Read + Send>),
    );
    let err = pipe(
        child
            .stderr
            .take()
            .map(|s| Box::new(s) as Box<dyn Read + Send>),
    );
    let status = loop {
        match child.try_wait().expect("wait for lbcs-world") {
            Some(status) => break Some(status),
            None if start.elapsed() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            None => std::thread::sleep(Duration::from_millis(5)),
        }
    };
    let elapsed = start.elapsed();
    Outcome {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
        elapsed,
    }
}

/// A scratch directory per case, and the command line the case runs.
fn command(case: &Case, dir: &Scratch) -> (Command, Option<PathBuf>, Option<String>) {
    let file_name = format!("{}.toml", case.name);
    let out_dir = dir.join("run-out");
    let (mut cmd, out, file) = match &case.run {
        Run::Check(text) => {
            let f = dir.file(&file_name, text);
            (world(&["check", path_str(&f)]), None, Some(file_name))
        }
        Run::Eval(text) => {
            let f = dir.file(&file_name, text);
            (world(&["eval", path_str(&f)]), None, Some(file_name))
        }
        Run::Reference(text, args) => {
            let mut a: Vec<String> = vec!["reference".into()];
            if let Some(text) = text {
                a.push(path_str(&dir.file(&file_name, text)).to_string());
            }
            a.push("--out".into());
            a.push(path_str(&out_dir).to_string());
            a.extend(args.iter().map(|s| s.to_string()));
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            (world(&a), Some(out_dir), None)
        }
        Run::CheckPath(bad) => {
            let (p, name) = bad_path(*bad, dir);
            (world(&["check", path_str(&p)]), None, Some(name))
        }
    };
    // A panic would print a backtrace: make sure it would show.
    cmd.env("RUST_BACKTRACE", "1")
        .env_remove("RUST_LOG")
        .current_dir(&dir.path);
    (cmd, out, file)
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("scratch paths are UTF-8")
}

fn bad_path(bad: BadPath, dir: &Scratch) -> (PathBuf, String) {
    match bad {
        BadPath::Missing => (dir.join("no-such-file.toml"), "no-such-file.toml".into()),
        BadPath::Directory => {
            let p = dir.join("a-directory");
            std::fs::create_dir_all(&p).expect("create directory");
            (p, "a-directory".into())
        }
        BadPath::NotUtf8 => {
            let p = dir.join("not-utf8.toml");
            std::fs::write(&p, b"name = \"x\"\n\xff\xfe = 1\n").expect("write file");
            (p, "not-utf8.toml".into())
        }
        BadPath::NoPermission => {
            use std::os::unix::fs::PermissionsExt;
            let p = dir.file("no-permission.toml", BASE);
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o000))
                .expect("chmod 000");
            (p, "no-permission.toml".into())
        }
    }
}

/// True when the process can still read a file it has no permission for (root).
fn permissions_are_bypassed(dir: &Scratch) -> bool {
    let (p, _) = bad_path(BadPath::NoPermission, dir);
    let readable = std::fs::read(&p).is_ok();
    let _ = std::fs::remove_file(&p);
    readable
}

/// Runs one case and returns everything wrong with the result (empty when it passes).
fn judge(case: &Case) -> Vec<String> {
    let dir = Scratch::new(&format!("bad-input-{}", case.name));
    if matches!(case.run, Run::CheckPath(BadPath::NoPermission)) && permissions_are_bypassed(&dir) {
        eprintln!(
            "case `{}`: skipped, this user can read a file with mode 000",
            case.name
        );
        return Vec::new();
    }
    let (cmd, out_dir, file) = command(case, &dir);
    let o = run_with_deadline(cmd, DEADLINE);
    let mut wrong = Vec::new();
    match o.status {
        None => wrong.push(format!("did not finish within {DEADLINE:?} (killed)")),
        Some(s) if s.code() != Some(2) => {
            wrong.push(format!("exit status {s}, expected exit code 2"))
        }
        Some(_) => {}
    }
    if !o.stdout.is_empty() {
        wrong.push(format!("wrote to stdout: {:?}", o.stdout));
    }
    if !o.stderr.starts_with("error:") {
        wrong.push("stderr does not start with `error:`".into());
    }
    let error_lines = o.stderr.lines().filter(|l| l.starts_with("error:")).count();
    if error_lines != 1 {
        wrong.push(format!(
            "stderr has {error_lines} `error:` lines, expected one message"
        ));
    }
    for panic_text in ["panicked", "RUST_BACKTRACE", "thread '", "stack backtrace"] {
        if o.stderr.contains(panic_text) {
            wrong.push(format!("stderr contains panic text `{panic_text}`"));
        }
    }
    if let Some(file) = &file
        && !o.stderr.contains(file.as_str())
    {
        wrong.push(format!("stderr does not name the file `{file}`"));
    }
    for want in &case.expect {
        if !o.stderr.contains(want.as_str()) {
            wrong.push(format!("stderr does not contain `{want}`"));
        }
    }
    if let Some(out) = out_dir
        && out.exists()
    {
        wrong.push(format!("left a run directory behind at {}", out.display()));
    }
    if wrong.is_empty() {
        return wrong;
    }
    vec![format!(
        "case `{}` ({}, {:.1?}):\n    - {}\n  stderr:\n{}",
        case.name,
        case.run_label(),
        o.elapsed,
        wrong.join("\n    - "),
        indent(&o.stderr)
    )]
}

impl Case {
    fn run_label(&self) -> String {
        match &self.run {
            Run::Check(_) => "check FILE".into(),
            Run::Eval(_) => "eval FILE".into(),
            Run::Reference(file, args) => format!(
                "reference{} {}",
                if file.is_some() { " FILE" } else { "" },
                args.join(" ")
            ),
            Run::CheckPath(p) => format!("check {p:?}"),
        }
    }
}

fn indent(text: &str) -> String {
    text.lines().map(|l| format!("    | {l}\n")).collect()
}

#[test]
fn every_bad_input_exits_2_with_one_clear_message() {
    let cases = cases();
    // Two at a time: the machines this runs on have two cores and other tests run too.
    let failures: Vec<String> = std::thread::scope(|s| {
        let chunks: Vec<_> = cases
            .chunks(cases.len().div_ceil(2))
            .map(|chunk| s.spawn(move || chunk.iter().flat_map(judge).collect::<Vec<_>>()))
            .collect();
        chunks
            .into_iter()
            .flat_map(|h| h.join().expect("case thread"))
            .collect()
    });
    assert!(
        failures.is_empty(),
        "{} of {} bad-input cases failed:\n\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn the_corpus_is_large_and_its_names_are_unique() {
    let cases = cases();
    assert!(cases.len() >= 30, "only {} cases", cases.len());
    let mut names: Vec<&str> = cases.iter().map(|c| c.name).collect();
    names.sort_unstable();
    let before = names.len();
    names.dedup();
    assert_eq!(before, names.len(), "case names must be unique");
    for c in &cases {
        assert!(!c.expect.is_empty(), "case `{}` expects nothing", c.name);
    }
}

/// Positive control: the base every file case edits is valid, so each case fails for its own
/// edit alone.
#[test]
fn the_base_scenario_passes_check() {
    let dir = Scratch::new("bad-input-base");
    let f = dir.file("base.toml", BASE);
    assert_eq!(
        BASE.lines().count(),
        BASE_LINES,
        "BASE_LINES is out of date"
    );
    let o = run_with_deadline(world(&["check", path_str(&f)]), DEADLINE);
    assert_eq!(
        o.status.and_then(|s| s.code()),
        Some(0),
        "the base scenario must pass `check`; stderr:\n{}",
        o.stderr
    );
    assert!(
        !o.stdout.is_empty(),
        "check says what the scenario describes"
    );
}

/// Positive control: the paper scenario printed by `lbcs-world scenario` passes `check`.
#[test]
fn the_printed_paper_scenario_passes_check() {
    let dir = Scratch::new("bad-input-paper");
    let printed = run_with_deadline(world(&["scenario"]), DEADLINE);
    assert_eq!(
        printed.status.and_then(|s| s.code()),
        Some(0),
        "{}",
        printed.stderr
    );
    assert!(
        printed.stdout.contains("[[swarm]]"),
        "scenario prints the paper scenario"
    );
    let f = dir.file("paper.toml", &printed.stdout);
    let o = run_with_deadline(world(&["check", path_str(&f)]), DEADLINE);
    assert_eq!(
        o.status.and_then(|s| s.code()),
        Some(0),
        "the printed paper scenario must pass `check`; stderr:\n{}",
        o.stderr
    );
    assert!(
        o.stderr.is_empty() || !o.stderr.contains("error"),
        "{}",
        o.stderr
    );
}

/// The harness itself can fail: a valid input and a wrong expectation are both reported.
#[test]
fn the_harness_reports_a_case_that_does_not_fail() {
    let valid = case("harness_self_test_valid", check(BASE), &["field `time.dt`"]);
    let found = judge(&valid);
    assert_eq!(
        found.len(),
        1,
        "a valid input must be reported as a failed case"
    );
    assert!(found[0].contains("expected exit code 2"), "{}", found[0]);
    assert!(found[0].contains("harness_self_test_valid"), "{}", found[0]);
    let wrong_field = case(
        "harness_self_test_wrong_field",
        check(edit(BASE, "count = 2", "count = 0")),
        &["field `swarm[0].radius`"],
    );
    let found = judge(&wrong_field);
    assert_eq!(
        found.len(),
        1,
        "a message naming another field must be reported"
    );
    assert!(
        found[0].contains("does not contain `field `swarm[0].radius``"),
        "{}",
        found[0]
    );
}
