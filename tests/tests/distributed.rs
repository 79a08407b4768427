//! The distributed run (`lbcs-world run`) against the single-process reference, with the real
//! binaries and real shared memory. Each test has its own iceoryx2 prefix and checks that
//! nothing of it is left in shared memory afterwards.

use std::path::Path;
use std::time::Duration;

use lbcs_tests::{
    Isolated, NoSpawnWorld, command, isolated, output, read, scenario_file, summary, world,
};

const DATA_FILES: [&str; 7] = [
    "scenario.toml",
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
    "events.jsonl",
    // dopri5 runs only.
    "trials.csv",
];

fn reference(
    iso: &Isolated,
    name: &str,
    scenario: Option<&Path>,
    extra: &[&str],
) -> std::path::PathBuf {
    let out = iso.scratch.join(name);
    let mut args = vec!["reference".to_string()];
    if let Some(s) = scenario {
        args.push(s.display().to_string());
    }
    args.extend(["--out".to_string(), out.display().to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = output(world(&args.iter().map(String::as_str).collect::<Vec<_>>()));
    // A shortened run does not arrive, so its verdict fails (exit 1); anything else is an error.
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "reference failed ({:?}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

fn meta(out: &Path) -> serde_json::Value {
    serde_json::from_str(&read(out, "meta.json")).expect("meta.json is JSON")
}

fn distributed(
    iso: &Isolated,
    name: &str,
    scenario: Option<&Path>,
    extra: &[&str],
) -> std::path::PathBuf {
    let out = iso.scratch.join(name);
    let run_id = iso.sub_run(name);
    let mut args = vec!["run".to_string()];
    if let Some(s) = scenario {
        args.push(s.display().to_string());
    }
    args.extend([
        "--out".to_string(),
        out.display().to_string(),
        "--run-id".into(),
        run_id.clone(),
    ]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = output(world(&args.iter().map(String::as_str).collect::<Vec<_>>()));
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "run {run_id} failed ({:?}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    // Nothing of a finished run may be left, before the next one starts.
    let left = iso.leftovers();
    assert!(
        left.is_empty(),
        "run {run_id} left shared memory behind: {left:?}"
    );
    out
}

/// The data files of two run directories are byte-identical; `scenario.toml` may differ only
/// in the lockstep window, which the variants change on purpose and which does not affect
/// the results.
fn assert_identical(a: &Path, b: &Path) {
    let without_window = |t: String| {
        t.lines()
            .filter(|l| !l.starts_with("window = "))
            .collect::<Vec<_>>()
            .join("\n")
    };
    for f in DATA_FILES {
        if f == "trials.csv" && !a.join(f).exists() {
            assert!(!b.join(f).exists(), "{f} only in {}", b.display());
            continue;
        }
        let (ta, tb) = if f == "scenario.toml" {
            (without_window(read(a, f)), without_window(read(b, f)))
        } else {
            (read(a, f), read(b, f))
        };
        assert!(
            ta == tb,
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// Where `lbcs-world run` with `flags` puts the agents of `scenario` (see `--placement`):
/// `auto` packs the agents of every scenario run here onto one CPU: the paper's two of 8
/// (8 × 16 pairs a round) and the three swarms' of 6 (6 × 18).
fn expected_placement(flags: &[&str]) -> &'static str {
    if flags.contains(&"--pin") {
        return "spread";
    }
    match flags.iter().position(|f| *f == "--placement") {
        Some(i) => match flags[i + 1] {
            "spread" => "spread",
            "pack" => "pack",
            "scheduler" => "scheduler",
            other => panic!("no placement `{other}`"),
        },
        None => "pack",
    }
}

/// Runs `scenario` distributed with each of `variants` (extra flags), twice each, and
/// compares every log byte for byte with the reference. Shortened runs (`--t-end`) end
/// before the swarms arrive; their verdict must then agree with the reference's.
fn bit_identical(test: &str, scenario: Option<&Path>, common: &[&str], variants: &[&[&str]]) {
    isolated(test, |iso| {
        let reference = reference(iso, "reference", scenario, common);
        let shortened = common.contains(&"--t-end");
        let expected = if shortened { "failed" } else { "ok" };
        assert_eq!(
            summary(&reference)["verdict"],
            expected,
            "verdict of the reference"
        );
        for (v, flags) in variants.iter().enumerate() {
            for rep in 0..2 {
                let args: Vec<&str> = common.iter().chain(flags.iter()).copied().collect();
                let out = distributed(iso, &format!("run{v}-{rep}"), scenario, &args);
                assert_identical(&reference, &out);
                let s = summary(&out);
                assert_eq!(s["verdict"], expected, "{flags:?}: {s}");
                assert_eq!(s["mode"], "run");
                // Spawned on one host: the agents and the monitor are woken by doorbells, and
                // the agents of a lockstep read each other's states on the state board.
                assert_eq!(meta(&out)["wake_ups"], "doorbells", "{flags:?}");
                assert_eq!(meta(&out)["peer_states"], "state board", "{flags:?}");
                assert_eq!(
                    meta(&out)["placement"],
                    expected_placement(flags),
                    "{flags:?}"
                );
                for key in ["steps", "accepted_steps", "rejected_steps"] {
                    assert_eq!(s[key], summary(&reference)[key], "{key} {flags:?}");
                }
            }
        }
    });
}

#[test]
fn paper_rk4_is_bit_identical_to_reference() {
    bit_identical(
        "paper-rk4",
        None,
        &[],
        &[&[], &["--window", "256", "--placement", "scheduler"]],
    );
}

#[test]
fn paper_strict_barrier_is_bit_identical() {
    bit_identical(
        "paper-w1",
        None,
        &["--t-end", "60"],
        &[&["--window", "1", "--pin"]],
    );
}

#[test]
fn paper_euler_is_bit_identical() {
    bit_identical(
        "paper-euler",
        None,
        &["--integrator", "euler", "--dt", "0.02"],
        &[&["--window", "512"]],
    );
    bit_identical(
        "paper-euler-w1",
        None,
        &["--integrator", "euler", "--dt", "0.02", "--t-end", "40"],
        &[&["--window", "1"]],
    );
}

#[test]
fn three_swarms_with_obstacle_are_bit_identical() {
    let s = scenario_file("three-swarms-obstacle.toml");
    bit_identical("three", Some(&s), &[], &[&["--window", "64"]]);
    bit_identical(
        "three-w1",
        Some(&s),
        &["--t-end", "40"],
        &[&["--window", "1"]],
    );
    bit_identical(
        "three-euler",
        Some(&s),
        &["--integrator", "euler"],
        &[&["--window", "128"]],
    );
}

#[test]
fn four_swarms_are_bit_identical() {
    let s = scenario_file("four-swarms.toml");
    bit_identical("four", Some(&s), &[], &[&["--window", "64"]]);
    bit_identical(
        "four-w1",
        Some(&s),
        &["--t-end", "40"],
        &[&["--window", "1"]],
    );
    bit_identical(
        "four-euler-w1",
        Some(&s),
        &["--t-end", "40", "--integrator", "euler"],
        &[&["--window", "1"]],
    );
}

/// Every step appears exactly once, in order, in each log.
#[test]
fn monitor_logs_every_step_exactly_once() {
    isolated("steps", |iso| {
        let out = distributed(iso, "run", None, &["--t-end", "100", "--window", "7"]);
        assert_eq!(summary(&out)["steps"], 2000);
        let steps = 2000u64;
        let lyap = read(&out, "lyapunov.csv");
        let rows: Vec<u64> = lyap
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert_eq!(rows, (0..=steps).collect::<Vec<_>>());
        let swarms = read(&out, "swarms.csv");
        let rows: Vec<(u64, String)> = swarms
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[0].parse().unwrap(), f[2].to_string())
            })
            .collect();
        let expected: Vec<(u64, String)> = (0..=steps)
            .flat_map(|s| [(s, "red".to_string()), (s, "blue".to_string())])
            .collect();
        assert_eq!(rows, expected);
        let traj = read(&out, "trajectory.csv");
        let mut traj_steps: Vec<u64> = traj
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert_eq!(traj_steps.len() as u64, (steps / 20 + 1) * 16);
        traj_steps.dedup();
        assert_eq!(traj_steps, (0..=steps).step_by(20).collect::<Vec<_>>());
    });
}

#[test]
fn ctrl_c_mid_run_exits_130_with_well_formed_partial_logs() {
    isolated("ctrlc", |iso| {
        let out = iso.scratch.join("run");
        let mut cmd = world(&[
            "run",
            "--window",
            "1",
            "--out",
            out.to_str().unwrap(),
            "--run-id",
            &iso.run_id,
        ]);
        cmd.stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        let pid = iso.spawn(cmd);
        // Wait until the run is well under way.
        let lyap = out.join("lyapunov.csv");
        let until = std::time::Instant::now() + Duration::from_secs(30);
        while std::fs::read_to_string(&lyap).map_or(0, |t| t.lines().count()) < 50 {
            assert!(std::time::Instant::now() < until, "the run never got going");
            std::thread::sleep(Duration::from_millis(20));
        }
        // SAFETY: kill has no memory-safety preconditions.
        unsafe {
            libc::kill(pid as i32, libc::SIGINT);
        }
        let status = iso.wait(pid, Duration::from_secs(15));
        assert_eq!(status.code(), Some(130), "Ctrl-C must give exit 130");
        let s = summary(&out);
        assert_eq!(s["verdict"], "interrupted");
        let text = read(&out, "lyapunov.csv");
        assert!(text.ends_with('\n'), "the last line is complete");
        let steps: Vec<u64> = text
            .lines()
            .skip(1)
            .map(|l| {
                assert_eq!(l.split(',').count(), 7, "well-formed row: {l}");
                l.split(',').next().unwrap().parse().unwrap()
            })
            .collect();
        assert!(
            steps.len() >= 49 && steps.len() < 16001,
            "a partial log: {} rows",
            steps.len()
        );
        assert_eq!(
            steps,
            (0..steps.len() as u64).collect::<Vec<_>>(),
            "consecutive steps from 0"
        );
        assert_eq!(s["steps"].as_u64(), steps.last().copied());
    });
}

#[test]
fn no_spawn_runs_with_processes_started_by_hand() {
    isolated("nospawn", |iso| {
        let reference = reference(iso, "reference", None, &["--t-end", "50"]);
        assert_eq!(
            summary(&reference)["verdict"],
            "failed",
            "t = 50 is too early to arrive"
        );
        let out = iso.scratch.join("run");
        let NoSpawnWorld {
            pid: world_pid,
            commands,
        } = iso.no_spawn_world(&out, 2, &["--t-end", "50"], &[]);
        assert!(commands[0][0].ends_with("lbcs-monitor"), "{commands:?}");
        assert!(commands[1][0].ends_with("lbcs-agent") && commands[1].contains(&"red".to_string()));
        assert!(
            commands[2][0].ends_with("lbcs-agent") && commands[2].contains(&"blue".to_string())
        );
        // A doorbell page named in the environment but not there is bad input, and stops
        // nothing else.
        let mut bogus = command(&commands[1]);
        bogus.env("LBCS_DOORBELLS_FD", "55");
        let bogus = output(bogus);
        let err = String::from_utf8_lossy(&bogus.stderr);
        assert_eq!(bogus.status.code(), Some(2), "{err}");
        assert!(
            err.contains("`LBCS_DOORBELLS_FD`") && !err.contains("panicked"),
            "{err}"
        );
        let pids: Vec<u32> = commands.iter().map(|c| iso.spawn(command(c))).collect();
        assert_eq!(
            iso.wait(world_pid, Duration::from_secs(60)).code(),
            Some(1),
            "not arrived by t = 50"
        );
        for pid in pids {
            assert_eq!(iso.wait(pid, Duration::from_secs(10)).code(), Some(0));
        }
        assert_identical(&reference, &out);
        // Processes started by hand have no doorbell page: iceoryx2's events wake them.
        assert_eq!(meta(&out)["wake_ups"], "iceoryx2 events");
        // Without a page there is no board: the agents subscribe to each other.
        assert_eq!(meta(&out)["peer_states"], "subscriptions");
        // Nor does the world pin them: whoever starts them places them.
        assert_eq!(meta(&out)["placement"], "scheduler");
    });
}

#[test]
fn a_second_agent_for_a_swarm_is_refused() {
    isolated("second", |iso| {
        let out = iso.scratch.join("run");
        let NoSpawnWorld {
            pid: world_pid,
            commands,
        } = iso.no_spawn_world(&out, 2, &["--t-end", "20"], &[]);
        // The first agent says when it holds the swarm's only publisher slot.
        let mut first_cmd = command(&commands[1]);
        first_cmd.arg("-v").stderr(std::process::Stdio::piped());
        let mut first_child = first_cmd.spawn().expect("spawn agent");
        let first = first_child.id();
        let stderr = first_child.stderr.take().expect("stderr");
        iso.adopt(first_child);
        let mut lines = std::io::BufRead::lines(std::io::BufReader::new(stderr));
        loop {
            let l = lines
                .next()
                .expect("the agent reports joining")
                .expect("utf8");
            if l.contains("joined run") {
                break;
            }
        }
        std::thread::spawn(move || for _ in lines {});
        let refused = output(command(&commands[1]));
        assert_eq!(
            refused.status.code(),
            Some(2),
            "the second agent is refused"
        );
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(
            err.contains("already has an agent") && err.contains("red"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        // The run is undisturbed: start the rest and it finishes cleanly.
        let others: Vec<u32> = [&commands[0], &commands[2]]
            .iter()
            .map(|c| iso.spawn(command(c)))
            .collect();
        assert_eq!(
            iso.wait(world_pid, Duration::from_secs(60)).code(),
            Some(1),
            "not arrived by t = 20"
        );
        for pid in others.into_iter().chain([first]) {
            assert_eq!(iso.wait(pid, Duration::from_secs(10)).code(), Some(0));
        }
        assert_eq!(summary(&out)["verdict"], "failed");
        assert_eq!(summary(&out)["steps"], 400, "the run went to its end");
    });
}

#[test]
fn an_agent_with_a_foreign_layout_is_refused() {
    isolated("layout", |iso| {
        let out = iso.scratch.join("run");
        let NoSpawnWorld {
            pid: world_pid,
            commands,
        } = iso.no_spawn_world(&out, 2, &["--t-end", "20"], &[]);
        let mut foreign = command(&commands[1]);
        foreign.args(["--layout-hash", "deadbeefdeadbeef"]);
        let o = output(foreign);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains("wire layout") && err.contains("deadbeefdeadbeef"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        // SAFETY: kill has no memory-safety preconditions.
        unsafe {
            libc::kill(world_pid as i32, libc::SIGINT);
        }
        assert_eq!(
            iso.wait(world_pid, Duration::from_secs(15)).code(),
            Some(130)
        );
    });
}

/// dopri5 across processes: every agent and the monitor take the same accept/reject decisions
/// from the error contributions in the headers, so the run equals the reference bit for bit —
/// with a strict barrier and with a wide window, on two, three and four swarms.
#[test]
fn dopri5_is_bit_identical_to_reference() {
    let dopri5: &[&str] = &["--integrator", "dopri5"];
    bit_identical(
        "dopri5-paper",
        None,
        dopri5,
        &[&["--window", "1"], &["--window", "512"]],
    );
    let three = scenario_file("three-swarms-obstacle.toml");
    bit_identical(
        "dopri5-three",
        Some(&three),
        dopri5,
        &[&["--window", "1"], &["--window", "64"]],
    );
    let four = scenario_file("four-swarms.toml");
    bit_identical(
        "dopri5-four",
        Some(&four),
        dopri5,
        &[&["--window", "1"], &["--window", "64"]],
    );
}

/// A crowded start with loose tolerances: steps are rejected (some because a stage left the
/// domain), rolled back in every agent, and the run still equals the reference.
#[test]
fn dopri5_rejections_are_taken_everywhere_alike() {
    let stiff = scenario_file("stiff-start.toml");
    bit_identical(
        "dopri5-stiff",
        Some(&stiff),
        &[],
        &[&["--window", "1"], &["--window", "100"]],
    );
}

/// Accuracy of the distributed adaptive run: at rtol = atol = 1e-10 the end state of the
/// paper scenario agrees with rk4 at dt = 0.002 (whose own error is far smaller) to 1e-7.
#[test]
fn dopri5_run_at_tight_tolerance_agrees_with_fine_rk4() {
    isolated("dopri5-accuracy", |iso| {
        let text = lbcs::scenario::PAPER_TOML
            .replacen("integrator = \"rk4\"", "integrator = \"dopri5\"", 1)
            .replacen("rtol = 1e-9", "rtol = 1e-10", 1)
            .replacen("atol = 1e-9", "atol = 1e-10", 1);
        assert!(
            text.contains("dopri5\"")
                && text.contains("rtol = 1e-10")
                && text.contains("atol = 1e-10")
        );
        let file = iso.scratch.file("tight.toml", &text);
        let adaptive = distributed(iso, "dopri5", Some(&file), &[]);
        let rk4 = reference(iso, "rk4", None, &["--dt", "0.002"]);
        let last_positions = |dir: &Path| -> Vec<(f64, f64)> {
            let text = read(dir, "trajectory.csv");
            let rows: Vec<Vec<&str>> = text
                .lines()
                .skip(1)
                .map(|l| l.split(',').collect())
                .collect();
            let last_step = rows.last().expect("rows")[0];
            assert_eq!(rows.last().unwrap()[1], "800.0", "ends at t = 800");
            rows.iter()
                .filter(|r| r[0] == last_step)
                .map(|r| (r[4].parse().unwrap(), r[5].parse().unwrap()))
                .collect()
        };
        let (a, b) = (last_positions(&adaptive), last_positions(&rk4));
        assert_eq!(a.len(), 16);
        assert_eq!(a.len(), b.len());
        let diff = a
            .iter()
            .zip(&b)
            .map(|(p, q)| (p.0 - q.0).abs().max((p.1 - q.1).abs()))
            .fold(0.0, f64::max);
        let s = summary(&adaptive);
        eprintln!(
            "dopri5 at 1e-10: {} accepted, {} rejected; max |x − x_rk4(0.002)| at t = 800: {diff:e}",
            s["accepted_steps"], s["rejected_steps"]
        );
        assert!(diff <= 1e-7, "{diff:e}");
        assert!(s["accepted_steps"].as_u64().is_some_and(|n| n > 100), "{s}");
    });
}

/// A ring of `swarms` swarms of 8 individuals, each starting in its own box and heading for
/// the opposite side, for `t_end` (rk4, dt 0.05), with every other setting at its default.
/// The ring's rk4 step: at the default 0.05 the ring of 64 diverged in its first step (L
/// rose 10³⁶-fold) and the run stopped there, on a violation; at 0.005 L falls for every K up
/// to 64 (as in the bench's K-scaling rows).
const RING_DT: f64 = 0.005;

fn ring_scenario(iso: &Isolated, swarms: usize, t_end: f64) -> std::path::PathBuf {
    let radius = 10.0 * swarms as f64 / std::f64::consts::PI + 20.0;
    let mut text = format!(
        "name = \"ring-{swarms}\"\n[time]\nt_end = {t_end}\ndt = {RING_DT}\n[monitor]\nsnapshots = [0.0]\n"
    );
    for k in 0..swarms {
        let a = std::f64::consts::TAU * k as f64 / swarms as f64;
        let (x, y) = (radius * a.cos(), radius * a.sin());
        text.push_str(&format!(
            "[[swarm]]\nname = \"s{k}\"\ncount = 8\ntarget = {{ center = [{:.3}, {:.3}], radius = 0.5 }}\n\
             start = {{ box = [[{:.3}, {:.3}], [{:.3}, {:.3}]], min_separation = 3.0 }}\n",
            -x,
            -y,
            x - 6.0,
            y - 6.0,
            x + 6.0,
            y + 6.0
        ));
    }
    iso.scratch.file(&format!("ring-{swarms}.toml"), &text)
}

/// K swarms on 2 cores, default supervision: the run starts and ends bit-identical to the
/// reference; the agent processes are spread over the CPUs (more than 4 small ones fill one
/// CPU); returns the run directory and how many agent processes served the swarms.
fn many_swarms(
    iso: &Isolated,
    swarms: usize,
    t_end: f64,
    extra: &[&str],
) -> (std::path::PathBuf, usize) {
    let s = ring_scenario(iso, swarms, t_end);
    let reference = reference(iso, "reference", Some(&s), &[]);
    let out = distributed(iso, "run", Some(&s), extra);
    assert_identical(&reference, &out);
    // Every step ran, none of them a violation: the rounds compared are the whole run's.
    let steps = (t_end / RING_DT).round() as u64;
    assert_eq!(summary(&reference)["steps"], steps);
    assert_eq!(summary(&reference)["violations"], 0);
    assert_eq!(summary(&out)["steps"], steps);
    assert_eq!(meta(&out)["placement"], "spread");
    assert_eq!(meta(&out)["wake_ups"], "doorbells");
    assert_eq!(meta(&out)["peer_states"], "state board");
    let processes = meta(&out)["agent_processes"]
        .as_u64()
        .expect("meta.json has agent_processes") as usize;
    (out, processes)
}

/// The sleeps per agent process and round in the laps the agents of a run of `swarms` swarms
/// served by `processes` processes wrote at `agent-{k}.laps` (a process that serves several
/// swarms counts each sleep for one of them), after checking that every swarm did every
/// round of `steps` rk4 steps.
fn wake_ups_per_process_round(iso: &Isolated, swarms: usize, processes: usize, steps: u64) -> f64 {
    let (mut sleeps, mut rounds) = (0u64, 0u64);
    for k in 0..swarms {
        let text = read(&iso.scratch.path, &format!("agent-{k}.laps"));
        for line in text.lines().skip(1) {
            let slept: u64 = line
                .split_whitespace()
                .nth(2)
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| panic!("agent {k}: `{line}` has no sleep count"));
            sleeps += slept;
            rounds += 1;
        }
    }
    assert_eq!(
        rounds,
        swarms as u64 * (steps * 4 - 1),
        "every swarm's rounds but its first"
    );
    sleeps as f64 / (rounds as f64 * processes as f64 / swarms as f64)
}

#[test]
fn sixteen_swarms_are_bit_identical_and_wake_each_agent_about_once_a_round() {
    isolated("ring16", |iso| {
        let laps = iso.scratch.join("agent-{k}.laps");
        let laps_arg = format!("--agent-arg=--round-times={}", laps.display());
        // One process per swarm: only the state that completes a round wakes the peers, so
        // each agent sleeps about once a round, where a ring from each of its 15 peers would
        // wake it up to 15 times.
        let (_, processes) = many_swarms(iso, 16, 0.1, &[&laps_arg, "--swarms-per-agent", "1"]);
        assert_eq!(processes, 16);
        let per_round = wake_ups_per_process_round(iso, 16, processes, 20);
        assert!(
            per_round <= 1.5,
            "{per_round:.2} wake-ups per agent and round"
        );
        // By default the 16 swarms share one agent process per CPU (8 each on 2 CPUs), each
        // of which sleeps at most about once a round for all of its swarms.
        let (_, processes) = many_swarms(iso, 16, 0.1, &[&laps_arg]);
        assert!(processes < 16, "{processes} agent processes for 16 swarms");
        let per_round = wake_ups_per_process_round(iso, 16, processes, 20);
        assert!(
            per_round <= 1.5,
            "{per_round:.2} wake-ups per agent process and round"
        );
    });
}

#[test]
fn sixty_four_swarms_start_with_default_settings_and_are_bit_identical() {
    isolated("ring64", |iso| {
        let (_, processes) = many_swarms(iso, 64, 0.1, &[]);
        assert!(processes < 64, "{processes} agent processes for 64 swarms");
    });
}

#[test]
fn swarms_per_agent_that_a_run_cannot_honour_is_refused_naming_the_flag() {
    isolated("shared-refused", |iso| {
        let out = iso.scratch.join("run");
        let refused = |extra: &[&str]| {
            let mut args = vec![
                "run",
                "--out",
                out.to_str().expect("utf-8 path"),
                "--run-id",
                &iso.run_id,
            ];
            args.extend_from_slice(extra);
            let o = output(world(&args));
            let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
            assert_eq!(o.status.code(), Some(2), "{extra:?}: {stderr}");
            assert!(stderr.contains("--swarms-per-agent"), "{extra:?}: {stderr}");
            stderr
        };
        let stderr = refused(&["--swarms-per-agent", "2", "--no-doorbells"]);
        assert!(
            stderr.contains("--no-doorbells") && stderr.contains("fix:"),
            "{stderr}"
        );
        assert!(refused(&["--swarms-per-agent", "2", "--no-spawn"]).contains("--no-spawn"));
        refused(&["--swarms-per-agent", "0"]);
        refused(&["--swarms-per-agent", "many"]);
        assert!(!out.join("summary.json").exists(), "nothing ran");
    });
}

#[test]
fn a_start_up_that_stalls_names_the_processes_that_did_not_connect() {
    isolated("startup-stall", |iso| {
        let paper = std::fs::read_to_string(scenario_file("paper.toml")).expect("paper.toml");
        let stalling = paper.replace("startup_timeout_ms = 5000", "startup_timeout_ms = 1");
        assert_ne!(paper, stalling, "paper.toml sets startup_timeout_ms = 5000");
        let file = iso.scratch.file("stall.toml", &stalling);
        let out = iso.scratch.join("run");
        let o = output(world(&[
            "run",
            file.to_str().expect("utf-8 path"),
            "--out",
            out.to_str().expect("utf-8 path"),
            "--run-id",
            &iso.run_id,
        ]));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{stderr}");
        // 1 ms after the last process that connected (or after the spawn): some did not.
        let line = stderr
            .lines()
            .find(|l| l.contains("did not all connect"))
            .unwrap_or_else(|| panic!("no start-up failure in: {stderr}"));
        assert!(
            line.contains("within startup_timeout_ms = 1 of the last one that did")
                && (line.contains("agent `red`")
                    || line.contains("agent `blue`")
                    || line.contains("the monitor"))
                && line.contains("of 3 connected"),
            "{line}"
        );
        assert!(
            stderr.contains("fix: ") && stderr.contains("[supervision] startup_timeout_ms"),
            "{stderr}"
        );
        // The processes the stop ladder ended say nothing of iceoryx2's own below errors.
        assert!(!stderr.contains("Detected dead node"), "{stderr}");
    });
}

/// Another user who tries to join a run is told whose run it is, with exit 2. Running a
/// process as another user takes root; elsewhere the test says it did not run.
#[test]
fn a_stranger_is_told_the_run_is_another_users() {
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!(
            "a_stranger_is_told_the_run_is_another_users: not run (needs root to act as another user)"
        );
        return;
    }
    isolated("stranger", |iso| {
        let out = iso.scratch.join("run");
        let NoSpawnWorld {
            pid: world_pid,
            commands,
        } = iso.no_spawn_world(&out, 2, &["--t-end", "5"], &[]);
        // A uid without a name: the run's files are root's and private to it.
        let mut stranger = command(&commands[1]);
        std::os::unix::process::CommandExt::uid(&mut stranger, 54_321);
        std::os::unix::process::CommandExt::gid(&mut stranger, 54_321);
        let refused = match stranger.output() {
            Ok(o) => o,
            Err(e) => {
                eprintln!(
                    "a_stranger_is_told_the_run_is_another_users: not run (uid 54321 cannot start the agent: {e})"
                );
                let pids: Vec<u32> = commands.iter().map(|c| iso.spawn(command(c))).collect();
                iso.wait(world_pid, Duration::from_secs(60));
                for pid in pids {
                    iso.wait(pid, Duration::from_secs(10));
                }
                return;
            }
        };
        let err = String::from_utf8_lossy(&refused.stderr);
        assert_eq!(refused.status.code(), Some(2), "{err}");
        assert!(
            err.contains(&format!(
                "run `{}` belongs to user `root` (uid 0)",
                iso.run_id
            )) && err.contains("private to the user who started it")
                && !err.contains("InternalError"),
            "{err}"
        );
        // The run goes on for its own user.
        let pids: Vec<u32> = commands.iter().map(|c| iso.spawn(command(c))).collect();
        assert_eq!(
            iso.wait(world_pid, Duration::from_secs(60)).code(),
            Some(1),
            "not arrived by t = 5"
        );
        for pid in pids {
            assert_eq!(iso.wait(pid, Duration::from_secs(10)).code(), Some(0));
        }
    });
}
