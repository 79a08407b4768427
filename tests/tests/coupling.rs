//! Asynchronous coupling, link impairments, pacing and replay, with the real binaries:
//! - a `latest` run with delay, jitter and loss replays byte for byte from its `inputs.csv`,
//!   also with an agent killed (kill -9) and restarted mid-run, and with a peer that ran
//!   ahead (a step computed with a peer's later step); a changed record does not replay;
//! - every age in `inputs.csv` is at least the link's delay;
//! - a lockstep run over delayed links equals `reference` byte for byte (and its replay);
//! - `rate = 1` keeps to the wall clock, and a paced run that cannot keep up counts misses.

use std::path::{Path, PathBuf};

use lbcs_tests::{Isolated, isolated, output, read, summary, world};

const LOGS: [&str; 4] = [
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
];

/// Two swarms of 6 that pass each other, 5 s of rk4 at dt 0.05 (100 steps); `time` and
/// `links` are added to the `[time]` table and as tables at the end.
fn scenario(time: &str, links: &str) -> String {
    format!(
        r#"name = "coupling"
seed = 11
[time]
t_end = 5.0
dt = 0.05
{time}
[[swarm]]
name = "red"
count = 6
target = {{ center = [30.0, 20.0], radius = 2.0 }}
start = {{ box = [[0.0, 0.0], [10.0, 10.0]] }}
[[swarm]]
name = "blue"
count = 6
target = {{ center = [0.0, 20.0], radius = 2.0 }}
start = {{ box = [[25.0, 0.0], [35.0, 10.0]] }}
{links}"#
    )
}

const IMPAIRED: &str = "[[link]]\ndelay_ms = 5\njitter_ms = 2\nloss = 0.05\n";

struct Ran {
    out: PathBuf,
    code: Option<i32>,
    stderr: String,
}

/// `lbcs-world COMMAND FILE --out DIR ARGS`, the file holding `text`.
fn world_on(iso: &Isolated, command: &str, name: &str, text: &str, args: &[&str]) -> Ran {
    let file = iso.scratch.file(&format!("{name}.toml"), text);
    let out = iso.scratch.join(name);
    let run_id = iso.sub_run(name);
    let mut all = vec![
        command,
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    if command == "run" {
        all.extend(["--run-id", &run_id]);
    }
    all.extend_from_slice(args);
    let o = output(world(&all));
    Ran {
        out,
        code: o.status.code(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// `lbcs-world replay DIR`: its exit code and stdout.
fn replay(dir: &Path) -> (Option<i32>, String) {
    let o = output(world(&["replay", dir.to_str().unwrap()]));
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
    )
}

/// The rows of `inputs.csv`: (step, swarm, peer, peer_step, age_ms).
fn inputs(dir: &Path) -> Vec<(u64, String, String, u64, f64)> {
    read(dir, "inputs.csv")
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[2].to_string(),
                f[3].to_string(),
                f[4].parse().unwrap(),
                f[5].parse().unwrap(),
            )
        })
        .collect()
}

/// Every step 0..steps of both swarms is recorded once, with the other swarm as its peer.
fn assert_every_step_recorded(dir: &Path, steps: u64) {
    let rows = inputs(dir);
    assert_eq!(rows.len() as u64, 2 * steps, "one row per step and agent");
    for (i, (step, swarm, peer, _, _)) in rows.iter().enumerate() {
        assert_eq!(*step, i as u64 / 2, "rows in step order");
        assert_ne!(swarm, peer);
    }
}

#[test]
fn a_latest_run_over_impaired_links_replays_byte_for_byte() {
    isolated("latest", |iso| {
        let text = scenario("coupling = \"latest\"", IMPAIRED);
        let run = world_on(iso, "run", "latest", &text, &[]);
        assert!(matches!(run.code, Some(0 | 1)), "{}", run.stderr);
        assert_eq!(summary(&run.out)["steps"], 100);
        assert_every_step_recorded(&run.out, 100);
        let rows = inputs(&run.out);
        assert!(
            rows.iter().all(|r| r.4 >= 5.0),
            "a state is older than its link's delay when used: {:?}",
            rows.iter().find(|r| r.4 < 5.0)
        );
        assert!(
            rows.iter().any(|r| r.3 < r.0),
            "no step computed with an older peer state: the run was not asynchronous"
        );
        let (code, said) = replay(&run.out);
        assert_eq!(code, Some(0), "{said}");
        assert!(said.contains("byte-identical over 100 steps"), "{said}");
        for f in LOGS {
            assert_eq!(read(&run.out, f), read(&run.out.join("replay"), f), "{f}");
        }

        // A replay does not just copy: a changed record gives other states from its step on.
        let changed = rows
            .iter()
            .position(|r| r.0 >= 30 && r.3 > 0)
            .expect("a record to change");
        let text = read(&run.out, "inputs.csv");
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        let mut f: Vec<String> = lines[changed + 1].split(',').map(str::to_owned).collect();
        f[4] = (rows[changed].3 - 1).to_string();
        lines[changed + 1] = f.join(",");
        std::fs::write(run.out.join("inputs.csv"), lines.join("\n") + "\n").unwrap();
        let (code, said) = replay(&run.out);
        assert_eq!(code, Some(1), "{said}");
        let step = rows[changed].0 + 1;
        assert!(said.contains(&format!("(step {step})")), "{said}");
    });
}

#[test]
fn a_latest_run_with_an_agent_killed_and_restarted_replays() {
    isolated("latest-kill", |iso| {
        let text = scenario("coupling = \"latest\"", IMPAIRED);
        let run = world_on(
            iso,
            "run",
            "kill",
            &text,
            &["--fault", "kill agent:red at_step=40"],
        );
        assert!(matches!(run.code, Some(0 | 1)), "{}", run.stderr);
        let s = summary(&run.out);
        assert_eq!(s["restarts"], 1, "{s}");
        assert_eq!(s["steps"], 100);
        assert_every_step_recorded(&run.out, 100);
        let (code, said) = replay(&run.out);
        assert_eq!(code, Some(0), "{said}");
    });
}

#[test]
fn a_peer_that_ran_ahead_is_replayed_in_causal_order() {
    isolated("latest-ahead", |iso| {
        // Red sleeps at step 30; blue goes on to the horizon, so red's next step uses a
        // state of blue from a later step than its own.
        let text = scenario("coupling = \"latest\"", "");
        let run = world_on(
            iso,
            "run",
            "ahead",
            &text,
            &["--fault", "delay agent:red at_step=30 duration_ms=200"],
        );
        assert!(matches!(run.code, Some(0 | 1)), "{}", run.stderr);
        assert_every_step_recorded(&run.out, 100);
        let ahead: Vec<_> = inputs(&run.out)
            .into_iter()
            .filter(|(step, swarm, _, peer_step, _)| swarm == "red" && peer_step > step)
            .collect();
        assert!(
            !ahead.is_empty(),
            "red never computed with a later state of blue"
        );
        let (code, said) = replay(&run.out);
        assert_eq!(code, Some(0), "{said}");
    });
}

#[test]
fn a_lockstep_run_over_delayed_links_is_the_reference() {
    isolated("lockstep-delay", |iso| {
        let text = scenario("", "[[link]]\ndelay_ms = 2\njitter_ms = 1\n");
        let run = world_on(iso, "run", "run", &text, &[]);
        let reference = world_on(iso, "reference", "reference", &text, &[]);
        assert!(matches!(run.code, Some(0 | 1)), "{}", run.stderr);
        for f in LOGS.iter().chain(&["events.jsonl"]) {
            assert_eq!(read(&run.out, f), read(&reference.out, f), "{f}");
        }
        assert_every_step_recorded(&run.out, 100);
        for (step, _, _, peer_step, age) in inputs(&run.out) {
            assert_eq!(peer_step, step, "lockstep computes with the same step");
            assert!(age >= 2.0, "step {step}: a state {age} ms old");
        }
        let (code, said) = replay(&run.out);
        assert_eq!(code, Some(0), "{said}");
    });
}

#[test]
fn a_paced_run_keeps_to_the_wall_clock() {
    isolated("paced", |iso| {
        // 3 s at rate 1: the last step is logged 3 s after the go.
        let text = scenario("t_end = 3.0\nrate = 1.0\ncoupling = \"latest\"", "");
        let text = text.replacen("t_end = 5.0\n", "", 1);
        let run = world_on(iso, "run", "paced", &text, &[]);
        assert!(matches!(run.code, Some(0 | 1)), "{}", run.stderr);
        let s = summary(&run.out);
        let wall = s["wall_from_go_s"].as_f64().expect("wall_from_go_s");
        let ratio = wall / 3.0;
        assert!(
            (0.95..=1.05).contains(&ratio),
            "3 s of simulated time took {wall} s of wall time (ratio {ratio})"
        );
        // 50 ms of wall time a step is ample, but a loaded machine may hold an agent up now
        // and then: what is checked is that misses are counted, and rare.
        let misses = s["deadline_misses"].as_u64().expect("deadline_misses");
        assert!(misses < 12, "{misses} of 120 steps finished late");
        let (code, said) = replay(&run.out);
        assert_eq!(code, Some(0), "{said}");

        // Steps of 0.5 ms of wall time over links of 5 ms cannot be on time.
        let text = scenario("t_end = 1.0\nrate = 100.0", "[[link]]\ndelay_ms = 5\n");
        let text = text.replacen("t_end = 5.0\n", "", 1);
        let late = world_on(iso, "run", "late", &text, &[]);
        assert!(matches!(late.code, Some(0 | 1)), "{}", late.stderr);
        let s = summary(&late.out);
        let misses = s["deadline_misses"].as_u64().expect("deadline_misses");
        assert!(misses >= 20, "{misses} misses of 40 late steps");
        let events = read(&late.out, "events.jsonl");
        let logged: u64 = events
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|e| e["kind"] == "deadline_miss")
            .map(|e| e["missed"].as_u64().unwrap())
            .sum();
        assert_eq!(logged, misses, "the events add up to the summary");
    });
}
