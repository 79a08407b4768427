//! Supervision and fault injection (DESIGN §7) with the real binaries: every fault of a run's
//! plan is carried out at its step, and a run that survives it leaves logs byte-identical to
//! the fault-free run. Each test has its own iceoryx2 domain and leaves nothing behind.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use lbcs::transport::leftovers;
use lbcs_tests::{Isolated, isolated, output, read, summary, world};

/// Logs that a recovered run must reproduce exactly.
const LOGS: [&str; 4] = [
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
];

/// The world's own events: what differs between a faulted and a fault-free run.
const WORLD_EVENTS: [&str; 5] = ["fault", "fault_end", "process_lost", "restart", "stall"];

/// The paper scenario to t = 100 (2000 rk4 steps); it does not arrive, so verdicts fail.
const SHORT: [&str; 2] = ["--t-end", "100"];

fn reference(iso: &Isolated) -> PathBuf {
    reference_of(iso, "reference", &SHORT, 1)
}

/// `lbcs-world reference` of the scenario `args` select, which must exit with `code`.
fn reference_of(iso: &Isolated, name: &str, args: &[&str], code: i32) -> PathBuf {
    let out = iso.scratch.join(name);
    let o = output(world(
        &[&["reference", "--out", out.to_str().unwrap()][..], args].concat(),
    ));
    assert_eq!(o.status.code(), Some(code), "reference {args:?}");
    out
}

struct Run {
    out: PathBuf,
    code: Option<i32>,
    stderr: String,
    wall: Duration,
}

fn run(iso: &Isolated, name: &str, extra: &[&str]) -> Run {
    run_of(iso, name, &SHORT, extra)
}

/// `lbcs-world run` of the scenario `scenario` selects, with `extra` (faults).
fn run_of(iso: &Isolated, name: &str, scenario: &[&str], extra: &[&str]) -> Run {
    let out = iso.scratch.join(name);
    let run_id = iso.sub_run(name);
    let mut args = vec!["run", "--out", out.to_str().unwrap(), "--run-id", &run_id];
    args.extend_from_slice(scenario);
    args.extend_from_slice(extra);
    let started = Instant::now();
    let o = output(world(&args));
    let left = iso.leftovers();
    assert!(
        left.is_empty(),
        "run {name} left shared memory behind: {left:?}"
    );
    Run {
        out,
        code: o.status.code(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        wall: started.elapsed(),
    }
}

fn events(dir: &Path) -> Vec<serde_json::Value> {
    read(dir, "events.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("an event is JSON"))
        .collect()
}

fn kinds(dir: &Path, kind: &str) -> Vec<serde_json::Value> {
    events(dir)
        .into_iter()
        .filter(|e| e["kind"] == kind)
        .collect()
}

/// The run's logs equal the reference's byte for byte, and so do its events once the world's
/// own (faults, losses, restarts) are set aside.
fn assert_recovered(reference: &Path, r: &Run, what: &str) {
    assert_recovered_as(reference, r, what, 1, &LOGS);
}

/// `inputs.csv` of a recovered lockstep run holds every step of every agent once, in order,
/// whatever was killed: successors record their own steps, a restarted monitor rewrites its
/// predecessor's last ones.
fn assert_inputs_once(r: &Run, what: &str) {
    let steps = summary(&r.out)["steps"].as_u64().unwrap();
    let rows: Vec<(u64, String, String, u64)> = read(&r.out, "inputs.csv")
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[2].into(),
                f[3].into(),
                f[4].parse().unwrap(),
            )
        })
        .collect();
    let per_step = rows.iter().take_while(|row| row.0 == 0).count() as u64;
    assert!(per_step >= 2, "{what}: inputs.csv has no step 0: {rows:?}");
    assert_eq!(
        rows.len() as u64,
        per_step * steps,
        "{what}: rows of inputs.csv"
    );
    for (i, (step, swarm, peer, peer_step)) in rows.iter().enumerate() {
        assert_eq!(
            *step,
            i as u64 / per_step,
            "{what}: inputs.csv row {i} of {swarm}/{peer}"
        );
        assert_eq!(
            peer_step, step,
            "{what}: lockstep computes with the same step"
        );
    }
}

/// [`assert_recovered`] for a run that exits with `code` and must reproduce `logs`.
fn assert_recovered_as(reference: &Path, r: &Run, what: &str, code: i32, logs: &[&str]) {
    assert_eq!(r.code, Some(code), "{what}: exit code\n{}", r.stderr);
    for &f in logs {
        assert!(
            read(reference, f) == read(&r.out, f),
            "{what}: {f} differs from the fault-free run"
        );
    }
    let model_events = |d: &Path| -> Vec<serde_json::Value> {
        events(d)
            .into_iter()
            .filter(|e| !WORLD_EVENTS.contains(&e["kind"].as_str().unwrap_or("")))
            .collect()
    };
    assert_eq!(
        model_events(reference),
        model_events(&r.out),
        "{what}: events"
    );
    assert_inputs_once(r, what);
    let (a, b) = (summary(reference), summary(&r.out));
    for key in [
        "verdict",
        "steps",
        "L_initial",
        "L_final",
        "max_relative_L_increase",
        "min_q",
        "min_w",
        "clearance",
        "arrival_t",
        "violations",
    ] {
        assert_eq!(a[key], b[key], "{what}: summary `{key}`");
    }
}

#[test]
fn an_agent_killed_at_ten_steps_is_restarted_and_the_logs_are_identical() {
    isolated("kill10", |iso| {
        let reference = reference(iso);
        let mut resumed_at = Vec::new();
        for (i, step) in [2u64, 5, 7, 50, 333, 500, 777, 1001, 1500, 1900]
            .into_iter()
            .enumerate()
        {
            let target = if i % 2 == 0 {
                "agent:red"
            } else {
                "agent:blue"
            };
            let fault = format!("kill {target} at_step={step}");
            let r = run(iso, &format!("kill{i}"), &["--fault", &fault]);
            assert_recovered(&reference, &r, &fault);
            let s = summary(&r.out);
            assert_eq!(
                (s["restarts"].as_u64(), s["faults"].as_u64()),
                (Some(1), Some(1)),
                "{fault}"
            );
            let restart = &kinds(&r.out, "restart")[0];
            assert!(
                restart["process"].as_str().unwrap().contains(&target[6..]),
                "{restart}"
            );
            resumed_at.push(restart["resume_round"].clone());
        }
        // Where in a step each successor took over (label % 4 ≠ 0: inside an RK4 step).
        eprintln!("successors resumed at rounds {resumed_at:?}");
    });
}

#[test]
fn a_lost_agent_with_restart_never_faults_the_run_with_exit_3() {
    isolated("never", |iso| {
        let r = run(
            iso,
            "never",
            &[
                "--fault",
                "kill agent:blue at_step=300",
                "--restart",
                "never",
            ],
        );
        assert_eq!(r.code, Some(3), "{}", r.stderr);
        for part in [
            "agent `blue`",
            "pid",
            "SIGKILL",
            "near step",
            "restart = \"never\"",
        ] {
            assert!(
                r.stderr.contains(part),
                "message names `{part}`: {}",
                r.stderr
            );
        }
        let s = summary(&r.out);
        assert_eq!(s["verdict"], "faulted");
        // The partial logs are whole lines, in order.
        let lyap = read(&r.out, "lyapunov.csv");
        assert!(lyap.ends_with('\n'));
        let steps: Vec<u64> = lyap
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert!(
            steps.windows(2).all(|w| w[1] == w[0] + 1) && steps.len() >= 300,
            "{} steps",
            steps.len()
        );
        assert_eq!(kinds(&r.out, "process_lost").len(), 1);
        // Detected as a loss (waitpid), not by the stall deadline.
        assert!(!r.stderr.contains("stalled"), "{}", r.stderr);
        eprintln!("restart = never: exit 3 after {:?}", r.wall);
    });
}

#[test]
fn term_and_panic_of_agents_are_survived() {
    isolated("termpanic", |iso| {
        let reference = reference(iso);
        for fault in [
            "term agent:red at_step=400",
            "panic agent:blue at_step=1200",
        ] {
            let name = fault.split_whitespace().next().unwrap();
            let r = run(iso, name, &["--fault", fault]);
            assert_recovered(&reference, &r, fault);
            let lost = &kinds(&r.out, "process_lost")[0];
            let status = lost["status"].as_str().unwrap();
            assert!(status.contains("exited with code"), "{fault}: {status}");
            assert_eq!(summary(&r.out)["restarts"], 1, "{fault}");
        }
    });
}

#[test]
fn a_short_stop_pauses_the_run_and_a_long_one_is_a_stall() {
    isolated("stop", |iso| {
        let reference = reference(iso);
        // stall_timeout_ms = 1500 through a scenario file.
        let text = lbcs::scenario::PAPER_TOML.replacen(
            "stall_timeout_ms = 2000",
            "stall_timeout_ms = 1500",
            1,
        );
        assert!(text.contains("stall_timeout_ms = 1500"));
        let file = iso.scratch.file("stall.toml", &text);
        let f = file.to_str().unwrap();
        let short = run(
            iso,
            "short",
            &[f, "--fault", "stop agent:blue at_step=200 duration_ms=300"],
        );
        assert_recovered(&reference, &short, "short stop");
        assert_eq!(summary(&short.out)["restarts"], 0);
        assert_eq!(kinds(&short.out, "fault_end").len(), 1, "continued");

        let long = run(
            iso,
            "long",
            &[f, "--fault", "stop agent:red at_step=200 duration_ms=5000"],
        );
        assert_recovered(&reference, &long, "long stop");
        let stall = kinds(&long.out, "stall");
        assert_eq!(stall.len(), 1, "{:?}", events(&long.out));
        assert!(
            stall[0]["process"].as_str().unwrap().contains("red"),
            "{}",
            stall[0]
        );
        assert_eq!(summary(&long.out)["restarts"], 1);
    });
}

#[test]
fn the_monitor_killed_twice_logs_every_step_exactly_once() {
    isolated("monitor2", |iso| {
        let reference = reference(iso);
        let r = run(
            iso,
            "monitor",
            &[
                "--fault",
                "kill monitor at_step=150",
                "--fault",
                "kill monitor at_step=1400",
            ],
        );
        assert_recovered(&reference, &r, "monitor killed twice");
        assert_eq!(summary(&r.out)["restarts"], 2);
    });
}

#[test]
fn every_process_killed_in_one_step_twice_and_the_monitor_after_is_survived() {
    isolated("together", |iso| {
        let reference = reference(iso);
        // Step 100: all three at once. The world reaps the exits together and must restart
        // each (it used to restart only the first), and with no child left its process group
        // is gone, so a successor must lead a new one. Step 104: both agents again, so each
        // successor needs a state of the other's predecessor that only the other's
        // successor can publish. Step 108: a monitor that resumes a window back from the
        // agents' successors.
        let faults = [
            "kill agent:red at_step=100",
            "kill agent:blue at_step=100",
            "kill monitor at_step=100",
            "kill agent:red at_step=104",
            "kill agent:blue at_step=104",
            "kill monitor at_step=108",
        ];
        let args: Vec<&str> = faults.iter().flat_map(|f| ["--fault", f]).collect();
        let r = run(iso, "together", &args);
        assert_recovered(&reference, &r, "all processes killed together");
        let s = summary(&r.out);
        assert_eq!(
            (s["restarts"].as_u64(), s["faults"].as_u64()),
            (Some(6), Some(6)),
            "{}",
            r.stderr
        );
        let restarted: Vec<String> = kinds(&r.out, "restart")
            .iter()
            .map(|e| e["process"].as_str().unwrap_or("").to_string())
            .collect();
        for who in ["red", "blue", "monitor"] {
            assert_eq!(
                restarted.iter().filter(|p| p.contains(who)).count(),
                2,
                "{who} restarted twice: {restarted:?}"
            );
        }
    });
}

#[test]
fn delay_and_drop_change_nothing_and_nan_fails_the_verdict_at_its_step() {
    isolated("cooperative", |iso| {
        let reference = reference(iso);
        let delay = run(
            iso,
            "delay",
            &["--fault", "delay agent:red at_step=100 duration_ms=200"],
        );
        assert_recovered(&reference, &delay, "delay");
        assert_eq!(summary(&delay.out)["restarts"], 0);
        let drop = run(iso, "drop", &["--fault", "drop agent:blue at_step=700"]);
        assert_recovered(&reference, &drop, "drop");
        assert_eq!(
            kinds(&drop.out, "stall").len(),
            1,
            "the lost publish is detected"
        );

        let nan = run(iso, "nan", &["--fault", "nan agent:red at_step=123"]);
        assert_eq!(nan.code, Some(1), "{}", nan.stderr);
        let v = kinds(&nan.out, "violation");
        assert_eq!(v[0]["set"], "non_finite");
        assert_eq!(v[0]["step"], 123);
        let s = summary(&nan.out);
        assert_eq!(s["verdict"], "failed");
        assert!(s["reason"].as_str().unwrap().contains("step 123"), "{s}");
    });
}

#[test]
fn one_agent_process_serving_both_swarms_survives_kill_drop_and_delay_as_one() {
    isolated("shared", |iso| {
        let reference = reference(iso);
        let shared = ["--swarms-per-agent", "2"];
        fn with<'a>(shared: &[&'a str], fault: &'a str) -> Vec<&'a str> {
            [shared, &["--fault", fault][..]].concat()
        }
        let processes = |r: &Run| {
            let meta: serde_json::Value =
                serde_json::from_str(&read(&r.out, "meta.json")).expect("meta.json is JSON");
            meta["agent_processes"].clone()
        };

        // A kill aimed at one swarm's agent ends the process that serves both; its successor
        // takes both over from the world's hand-over.
        let kill = run(iso, "kill", &with(&shared, "kill agent:blue at_step=500"));
        assert_recovered(&reference, &kill, "kill");
        assert_eq!(processes(&kill), 1);
        assert_eq!(summary(&kill.out)["restarts"], 1);
        let restart = &kinds(&kill.out, "restart")[0];
        let process = restart["process"].as_str().expect("a process label");
        assert!(
            process.contains("red") && process.contains("blue"),
            "{restart}"
        );

        // A publish one swarm drops stalls the other, which waits for it in the same thread:
        // the world kills the process that holds the run up and its successor recomputes.
        let drop = run(iso, "drop", &with(&shared, "drop agent:red at_step=700"));
        assert_recovered(&reference, &drop, "drop");
        assert_eq!(
            kinds(&drop.out, "stall").len(),
            1,
            "the lost publish is detected"
        );
        assert_eq!(summary(&drop.out)["restarts"], 1);

        // A delay of one swarm holds up its process, and nothing else happens.
        let delay = run(
            iso,
            "delay",
            &with(&shared, "delay agent:blue at_step=100 duration_ms=200"),
        );
        assert_recovered(&reference, &delay, "delay");
        assert_eq!(summary(&delay.out)["restarts"], 0);
    });
}

/// Processes whose command line mentions `needle`.
fn processes_with(needle: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        if String::from_utf8_lossy(&cmdline).contains(needle) {
            pids.push(pid);
        }
    }
    pids
}

#[test]
fn a_killed_world_takes_its_children_along_and_the_next_run_works() {
    isolated("worldkill", |iso| {
        let out = iso.scratch.join("run");
        let args = [
            "run",
            "--out",
            out.to_str().unwrap(),
            "--run-id",
            &iso.run_id,
            "--t-end",
            "100",
        ];
        let killed = output(world(
            &[&args[..], &["--fault", "kill world at_step=500"]].concat(),
        ));
        assert_eq!(killed.status.code(), None, "the world died by a signal");
        let died = Instant::now();
        while !processes_with(&iso.run_id).is_empty() {
            assert!(
                died.elapsed() < Duration::from_secs(2),
                "children outlived the world: {:?}",
                processes_with(&iso.run_id)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        // The same run id in the same place: the world cleans up its dead predecessor.
        let again = output(world(&args));
        assert_eq!(
            again.status.code(),
            Some(1),
            "{}",
            String::from_utf8_lossy(&again.stderr)
        );
        assert_eq!(summary(&out)["steps"], 2000);
    });
}

#[test]
fn everything_a_run_creates_is_private_to_its_owner() {
    isolated("private", |iso| {
        let out = iso.scratch.join("run");
        let w = iso.no_spawn_world(&out, 2, &["--t-end", "10"], &[]);
        let mut checked = 0;
        for dir in [
            "/dev/shm",
            leftovers::ROOT_PATH,
            leftovers::NODES,
            leftovers::SERVICES,
        ] {
            for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                // iceoryx2's 16-byte per-version management file is shared by design.
                if name.starts_with(&iso.prefix) && !name.ends_with(".global_mgmt") {
                    let mode = e.metadata().unwrap().permissions().mode();
                    assert_eq!(mode & 0o077, 0, "{dir}/{name} is open to others ({mode:o})");
                    checked += 1;
                }
            }
        }
        assert!(checked >= 10, "found only {checked} files of the run");
        for e in std::fs::read_dir(&out).unwrap().flatten() {
            let mode = e.metadata().unwrap().permissions().mode();
            assert_eq!(mode & 0o077, 0, "{} ({mode:o})", e.path().display());
        }
        let mode = std::fs::metadata(&out).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "run directory ({mode:o})");
        // Let the run go to its end, and check the files it wrote as well.
        let pids: Vec<u32> = w
            .commands
            .iter()
            .map(|c| iso.spawn(lbcs_tests::command(c)))
            .collect();
        assert_eq!(
            iso.wait(w.pid, Duration::from_secs(60)).code(),
            Some(1),
            "not arrived by t = 10"
        );
        for p in pids {
            assert_eq!(iso.wait(p, Duration::from_secs(10)).code(), Some(0));
        }
        for e in std::fs::read_dir(&out).unwrap().flatten() {
            let mode = e.metadata().unwrap().permissions().mode();
            assert_eq!(mode & 0o077, 0, "{} ({mode:o})", e.path().display());
        }
    });
}

/// `--chaos 3` in four runs at once (four seeds, hence four fault plans): each survives its
/// faults with logs equal to its own fault-free reference, and none disturbs another.
#[test]
fn four_runs_at_once_with_chaos_do_not_disturb_each_other() {
    isolated("chaos4", |iso| {
        let mut runs = Vec::new();
        for seed in 1..=4 {
            let text =
                lbcs::scenario::PAPER_TOML.replacen("seed = 1 ", &format!("seed = {seed} "), 1);
            assert!(text.contains(&format!("seed = {seed} ")));
            let file = iso.scratch.file(&format!("seed{seed}.toml"), &text);
            let reference = iso.scratch.join(&format!("reference{seed}"));
            let o = output(world(
                &[
                    &[
                        "reference",
                        file.to_str().unwrap(),
                        "--out",
                        reference.to_str().unwrap(),
                    ][..],
                    &SHORT,
                ]
                .concat(),
            ));
            assert_eq!(o.status.code(), Some(1));
            runs.push((
                file,
                reference,
                iso.scratch.join(&format!("chaos{seed}")),
                iso.sub_run(&format!("chaos{seed}")),
            ));
        }
        let threads: Vec<_> = runs
            .iter()
            .map(|(file, _, out, run_id)| {
                let mut cmd = world(
                    &[
                        &[
                            "run",
                            file.to_str().unwrap(),
                            "--out",
                            out.to_str().unwrap(),
                            "--run-id",
                            run_id,
                            "--chaos",
                            "3",
                        ][..],
                        &SHORT,
                    ]
                    .concat(),
                );
                cmd.stderr(std::process::Stdio::piped());
                let child = cmd.spawn().expect("spawn world");
                std::thread::spawn(move || child.wait_with_output().expect("wait for world"))
            })
            .collect();
        for (t, (_, reference, out, _)) in threads.into_iter().zip(&runs) {
            let o = t.join().expect("thread");
            let r = Run {
                out: out.clone(),
                code: o.status.code(),
                stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
                wall: Duration::ZERO,
            };
            assert_recovered(reference, &r, &out.display().to_string());
            assert_eq!(summary(out)["faults"], 3, "{}", out.display());
            assert_eq!(kinds(out, "fault").len(), 3);
        }
    });
}

/// The logs of a dopri5 run: the per-step logs and every trial, rejected ones included.
const ADAPTIVE_LOGS: [&str; 5] = [
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
    "trials.csv",
];

/// trials.csv as (accepted, step) per trial.
fn trials(dir: &Path) -> Vec<(bool, u64)> {
    read(dir, "trials.csv")
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[4] == "1", f[5].parse().unwrap())
        })
        .collect()
}

#[test]
fn a_dopri5_agent_killed_in_each_stage_of_a_rejected_trial_resumes_identically() {
    isolated("dopri5kill", |iso| {
        let scenario = lbcs_tests::scenario_file("three-swarms-obstacle.toml");
        let args = [scenario.to_str().unwrap(), "--integrator", "dopri5"];
        let reference = reference_of(iso, "reference", &args, 0);
        // The first trial after the start that the controller rejects, and the decision round
        // that began it: its stages publish the states labelled begun + 1 ..= begun + 7.
        let rejected = trials(&reference)
            .iter()
            .position(|&(accepted, step)| !accepted && step > 0)
            .expect("the obstacle scenario rejects a step on the way")
            as u64;
        let begun = rejected * 7;
        // With window 1 a kill at_round = R finds its agent's last state at R − 1 or R.
        for (i, round) in (begun + 2..=begun + 7).enumerate() {
            let target = format!("agent:{}", i % 3);
            let fault = format!("kill {target} at_round={round}");
            let r = run_of(
                iso,
                &format!("kill{i}"),
                &args,
                &["--window", "1", "--fault", &fault],
            );
            assert_recovered_as(&reference, &r, &fault, 0, &ADAPTIVE_LOGS);
            let restart = &kinds(&r.out, "restart")[0];
            let resumed = restart["resume_round"].as_u64().expect("a resume round");
            assert!(
                (begun + 1..=begun + 7).contains(&resumed),
                "{fault}: resumed at {resumed}, outside rejected trial {rejected} (rounds {}..={})",
                begun + 1,
                begun + 7
            );
            let s = summary(&r.out);
            assert_eq!(
                s["rejected_steps"],
                summary(&reference)["rejected_steps"],
                "{fault}"
            );
        }
    });
}

#[test]
fn a_dopri5_run_survives_kills_of_agents_and_monitor_during_its_rejections() {
    isolated("dopri5stiff", |iso| {
        let scenario = lbcs_tests::scenario_file("stiff-start.toml");
        let args = [scenario.to_str().unwrap()];
        let reference = reference_of(iso, "reference", &args, 0);
        let streak = trials(&reference)
            .iter()
            .take_while(|&&(accepted, _)| !accepted)
            .count();
        assert!(
            streak >= 14,
            "the stiff start rejects {streak} trials first"
        );
        // Every kill lands in the opening streak of rejections (rounds 1 ..= 7·streak).
        let faults = [
            "kill agent:red at_round=20",
            "kill monitor at_round=33",
            "kill agent:blue at_round=47",
            "kill monitor at_round=61",
            "kill agent:red at_round=90",
        ];
        let mut extra = vec!["--window", "4"];
        for f in &faults {
            extra.extend(["--fault", f]);
        }
        let r = run_of(iso, "kills", &args, &extra);
        assert_recovered_as(&reference, &r, "five kills", 0, &ADAPTIVE_LOGS);
        assert_eq!(summary(&r.out)["restarts"], 5);
    });
}
