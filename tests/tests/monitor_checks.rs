//! The monitor as the run's independent judge, with the real binaries: it computes T, the
//! collision sets and (at its stride) S and every velocity from the published positions
//! itself, and reports any claim of an agent that they contradict as a `mismatch`
//! violation at its step. A fault-free run never has one: every run of
//! `tests/tests/distributed.rs` compares its `events.jsonl` with the reference's byte for
//! byte, on every scenario of `scenarios/`.

use std::path::{Path, PathBuf};

use lbcs_tests::{Isolated, isolated, output, read, summary, world};

/// The paper scenario to t = 20 (400 rk4 steps; the swarms do not arrive, so verdicts fail).
const SHORT: [&str; 2] = ["--t-end", "20"];

const LOGS: [&str; 4] = [
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
];

struct Run {
    out: PathBuf,
    code: Option<i32>,
    stderr: String,
}

/// `lbcs-world run` (or `reference`, `command`) with `args`, into `name`.
fn world_command(iso: &Isolated, command: &str, name: &str, args: &[&str]) -> Run {
    let out = iso.scratch.join(name);
    let run_id = iso.sub_run(name);
    let mut all = vec![command, "--out", out.to_str().unwrap()];
    if command == "run" {
        all.extend(["--run-id", &run_id]);
    }
    all.extend_from_slice(args);
    let o = output(world(&all));
    let left = iso.leftovers();
    assert!(
        left.is_empty(),
        "{name} left shared memory behind: {left:?}"
    );
    Run {
        out,
        code: o.status.code(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

fn events(dir: &Path) -> Vec<serde_json::Value> {
    read(dir, "events.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("an event is JSON"))
        .collect()
}

fn mismatches(dir: &Path) -> Vec<serde_json::Value> {
    events(dir)
        .into_iter()
        .filter(|e| e["kind"] == "violation" && e["set"] == "mismatch")
        .collect()
}

/// The rows of a CSV log up to (without) step `step`.
fn rows_before(dir: &Path, file: &str, step: u64) -> Vec<String> {
    read(dir, file)
        .lines()
        .skip(1)
        .take_while(|l| l.split(',').next().and_then(|s| s.parse::<u64>().ok()) < Some(step))
        .map(str::to_owned)
        .collect()
}

/// A faulted run fails at the fault's step with `mismatch` violations of `swarm`, exactly
/// the `quantities` named; up to that step its logs are the fault-free run's.
fn assert_caught(reference: &Path, run: &Run, step: u64, swarm: &str, quantities: &[&str]) {
    assert_eq!(run.code, Some(1), "exit code\n{}", run.stderr);
    let s = summary(&run.out);
    assert_eq!(s["verdict"], "failed");
    assert_eq!(s["steps"], step, "the run stops at the step it was caught");
    let reason = s["reason"].as_str().unwrap();
    assert!(reason.contains(&format!("step {step}")), "{reason}");
    let found = mismatches(&run.out);
    assert!(!found.is_empty(), "no mismatch reported");
    for m in &found {
        assert_eq!(m["step"], step, "{m}");
        assert_eq!(m["swarm"], swarm, "{m}");
        assert_eq!(m["agent"], format!("agent:{swarm}"), "{m}");
        assert_ne!(m["claimed"], m["found"], "{m}");
    }
    for q in quantities {
        assert!(
            found.iter().any(|m| m["quantity"] == *q),
            "no mismatch of {q}: {found:?}"
        );
    }
    for f in LOGS {
        assert_eq!(
            rows_before(reference, f, step),
            rows_before(&run.out, f, step),
            "{f} before the fault"
        );
    }
}

#[test]
fn a_lying_agent_is_caught_at_its_step() {
    isolated("lie", |iso| {
        let reference = world_command(iso, "reference", "reference", &SHORT).out;
        let lie = world_command(
            iso,
            "run",
            "lie",
            &[&SHORT[..], &["--fault", "lie agent:red at_step=123"]].concat(),
        );
        // Its positions are true: only the T and the smallest Q of its header are wrong.
        assert_caught(&reference, &lie, 123, "red", &["T", "min_q"]);
        let found = mismatches(&lie.out);
        assert!(
            found
                .iter()
                .all(|m| m["quantity"] == "T" || m["quantity"] == "min_q"),
            "{found:?}"
        );
        // At step 0 too, where the claim rides on the first state after the start.
        let first = world_command(
            iso,
            "run",
            "lie0",
            &[&SHORT[..], &["--fault", "lie agent:blue at_step=0"]].concat(),
        );
        assert_caught(&reference, &first, 0, "blue", &["T", "min_q"]);
    });
}

#[test]
fn a_corrupted_sample_is_caught_at_its_step() {
    isolated("corrupt", |iso| {
        // Every step's positions in trajectory.csv, to compare the one that was corrupted.
        let text =
            lbcs::scenario::PAPER_TOML.replace("trajectory_every = 20", "trajectory_every = 1");
        let file = iso.scratch.file("every-step.toml", &text);
        let scenario = [file.to_str().unwrap(), SHORT[0], SHORT[1]];
        let reference = world_command(iso, "reference", "reference", &scenario).out;
        let corrupt = world_command(
            iso,
            "run",
            "corrupt",
            &[&scenario[..], &["--fault", "corrupt agent:blue at_step=77"]].concat(),
        );
        assert_caught(&reference, &corrupt, 77, "blue", &["positions"]);
        let first = &mismatches(&corrupt.out)[0];
        assert_eq!(
            first["quantity"], "positions",
            "the digest is checked first"
        );
        assert!(
            first["message"]
                .as_str()
                .unwrap()
                .contains("changed on its way"),
            "{first}"
        );
        // One bit of one x differs from the fault-free run's positions, nothing else (the
        // velocities computed from them differ, and are what the other agent used).
        let row = |dir: &Path| -> Vec<String> {
            read(dir, "trajectory.csv")
                .lines()
                .filter(|l| l.starts_with("77,"))
                .map(|l| l.split(',').take(6).collect::<Vec<_>>().join(","))
                .collect()
        };
        let (want, got) = (row(&reference), row(&corrupt.out));
        assert_eq!(want.len(), got.len(), "step 77 is in trajectory.csv");
        let differ: Vec<_> = want.iter().zip(&got).filter(|(a, b)| a != b).collect();
        assert_eq!(differ.len(), 1, "{differ:?}");
        let x = |l: &str| l.split(',').nth(4).unwrap().parse::<f64>().unwrap();
        let (a, b) = (x(differ[0].0), x(differ[0].1));
        assert_eq!(a.to_bits() ^ b.to_bits(), 1, "{a} vs {b}");
    });
}

#[test]
fn a_stride_of_full_checks_logs_the_same_bits_and_continue_keeps_going() {
    isolated("stride", |iso| {
        let text = lbcs::scenario::PAPER_TOML;
        let with = |name: &str, extra: &str| -> PathBuf {
            let edited = text.replace("[monitor]\n", &format!("[monitor]\n{extra}\n"));
            assert_ne!(edited, text, "the paper scenario has a [monitor] table");
            iso.scratch.file(name, &edited)
        };
        let every = with("every.toml", "verify_every = 1");
        let stride = with("stride.toml", "verify_every = 7");
        let reference = world_command(iso, "reference", "reference", &SHORT).out;
        for (name, file) in [("every", &every), ("stride", &stride)] {
            let args = [file.to_str().unwrap(), SHORT[0], SHORT[1]];
            let run = world_command(iso, "run", name, &args);
            assert_eq!(
                run.code,
                Some(1),
                "{name}: shortened runs fail\n{}",
                run.stderr
            );
            for f in LOGS {
                assert!(read(&reference, f) == read(&run.out, f), "{name}: {f}");
            }
            assert!(mismatches(&run.out).is_empty(), "{name}");
            let resolved = read(&run.out, "scenario.toml");
            let value = if name == "every" { 1 } else { 7 };
            assert!(
                resolved.contains(&format!("verify_every = {value}")),
                "{resolved}"
            );
        }
        // With on_violation = "continue" a lie is reported at its step and the run goes on.
        let go_on = iso.scratch.file(
            "continue.toml",
            &text.replace("on_violation = \"abort\"", "on_violation = \"continue\""),
        );
        let run = world_command(
            iso,
            "run",
            "continue",
            &[
                go_on.to_str().unwrap(),
                SHORT[0],
                SHORT[1],
                "--fault",
                "lie agent:red at_step=50",
            ],
        );
        assert_eq!(run.code, Some(1), "{}", run.stderr);
        assert_eq!(summary(&run.out)["steps"], 400);
        let steps: Vec<_> = mismatches(&run.out)
            .iter()
            .map(|m| m["step"].clone())
            .collect();
        assert!(
            !steps.is_empty() && steps.iter().all(|s| s == 50),
            "{steps:?}"
        );
    });
}
