//! The Python client `examples/python/watch.py` (iceoryx2's PyPI wheel, ctypes mirrors of the
//! wire types) against a live distributed run: what it reads from shared memory must be exactly
//! what the monitor logs. The venv is set up on first use (`lbcs_tests::tools`).

use std::collections::{BTreeSet, HashMap};
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use lbcs_tests::{isolated, read, scenario_file, summary, tools};

/// Generous limits that only guard against a deadlock; nothing here measures time.
const RUN_LIMIT: Duration = Duration::from_secs(600);
const EXIT_LIMIT: Duration = Duration::from_secs(60);

fn watch_py() -> std::path::PathBuf {
    tools::workspace().join("examples/python/watch.py")
}

/// The paper scenario with every step in trajectory.csv (`[monitor] trajectory_every = 1`).
fn paper_every_step() -> String {
    let text = std::fs::read_to_string(scenario_file("paper.toml")).expect("read paper.toml");
    let mut section = String::new();
    let mut replaced = 0;
    let lines: Vec<String> = text
        .lines()
        .map(|l| {
            let t = l.trim();
            if t.starts_with('[') {
                section = t.to_string();
            }
            if section == "[monitor]" && t.starts_with("trajectory_every") {
                replaced += 1;
                "trajectory_every = 1".to_string()
            } else {
                l.to_string()
            }
        })
        .collect();
    assert_eq!(
        replaced, 1,
        "paper.toml has one `trajectory_every` key in [monitor]"
    );
    lines.join("\n") + "\n"
}

/// Passes a child's stderr on to the test's output (shown when the test fails).
fn forward_stderr(program: &str, stderr: impl Read + Send + 'static) {
    let name = Path::new(program)
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{name}: {l}");
        }
    });
}

type Row = (u64, String, u32);

/// `step,t,swarm,id,x,y[,...]` rows keyed by (step, swarm, id), values (t, x, y) as f64.
fn positions(text: &str, what: &str) -> HashMap<Row, [f64; 3]> {
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_else(|| panic!("{what} is empty"));
    assert!(
        header.starts_with("step,t,swarm,id,x,y"),
        "{what} header: {header}"
    );
    let mut rows = HashMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert!(f.len() >= 6, "{what}: short row {l}");
        let num = |s: &str| -> f64 {
            s.parse()
                .unwrap_or_else(|e| panic!("{what}: `{s}` in {l}: {e}"))
        };
        let key = (
            f[0].parse().expect("step"),
            f[2].to_string(),
            f[3].parse().expect("id"),
        );
        let old = rows.insert(key, [num(f[1]), num(f[4]), num(f[5])]);
        assert!(old.is_none(), "{what}: row {l} appears twice");
    }
    rows
}

#[test]
fn watch_py_reads_the_positions_the_monitor_logs() {
    let python = tools::venv_python();
    isolated("pywatch", |iso| {
        // The script's prefix is the Rust side's (FNV-1a of the run id).
        let o = Command::new(&python)
            .arg(watch_py())
            .args([&iso.run_id, "--prefix"])
            .output()
            .expect("run watch.py --prefix");
        assert!(o.status.success(), "{o:?}");
        assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), iso.prefix);
        // Its copy of the wire layout is the Rust one (else it refuses to read the run).
        let o = Command::new(&python)
            .current_dir(watch_py().parent().unwrap())
            .env("PYTHONDONTWRITEBYTECODE", "1") // no __pycache__ in the source tree
            .args(["-c", "import watch; print(watch.LAYOUT_HASH)"])
            .output()
            .expect("import watch");
        assert!(o.status.success(), "{o:?}");
        assert_eq!(
            String::from_utf8_lossy(&o.stdout).trim(),
            lbcs::protocol::LAYOUT_HASH.to_string(),
            "LAYOUT_DESCRIPTION in examples/python/watch.py must equal the one in common/src/protocol/"
        );

        let scenario = iso
            .scratch
            .file("paper-every-step.toml", &paper_every_step());
        let out = iso.scratch.join("run");
        let csv = iso.scratch.join("watch.csv");
        let world_run = iso.no_spawn_world(&out, 2, &[scenario.to_str().unwrap()], &[]);
        let (world_pid, commands) = (world_run.pid, world_run.commands);

        // The watcher first, so that it is subscribed before the first state is published.
        let mut watcher = Command::new(&python)
            .arg(watch_py())
            .arg(&iso.run_id)
            .arg("--csv")
            .arg(&csv)
            .args(["--until-final", "--timeout", "120"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn watch.py");
        let watcher_pid = watcher.id();
        let stdout = watcher.stdout.take().expect("stdout");
        let mut stderr = watcher.stderr.take().expect("stderr");
        iso.adopt(watcher);
        let err_text = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        });
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout).lines();
            let _ = tx.send(lines.next());
            for _ in lines {}
        });
        let first = rx
            .recv_timeout(EXIT_LIMIT * 2)
            .expect("watch.py says when it is subscribed");
        if !matches!(&first, Some(Ok(l)) if l.starts_with("subscribed")) {
            let status = iso.wait(watcher_pid, EXIT_LIMIT);
            let err = err_text.join().expect("stderr reader");
            panic!("watch.py did not subscribe ({status}): first line {first:?}; stderr: {err}");
        }

        let pids: Vec<u32> = commands
            .iter()
            .map(|c| {
                let mut child = Command::new(&c[0])
                    .args(&c[1..])
                    .stderr(Stdio::piped())
                    .spawn()
                    .expect("spawn a process of the run");
                let pid = child.id();
                forward_stderr(&c[0], child.stderr.take().expect("stderr"));
                iso.adopt(child);
                pid
            })
            .collect();
        assert_eq!(
            iso.wait(world_pid, RUN_LIMIT).code(),
            Some(0),
            "the paper scenario arrives"
        );
        for pid in pids {
            assert_eq!(iso.wait(pid, EXIT_LIMIT).code(), Some(0));
        }
        let status = iso.wait(watcher_pid, EXIT_LIMIT);
        let err = err_text.join().expect("stderr reader");
        eprintln!("watch.py: {err}");
        // --until-final: exit 0 also says the final step of every swarm arrived.
        assert_eq!(status.code(), Some(0), "watch.py failed: {err}");
        assert!(!err.contains("Traceback"), "{err}");

        let s = summary(&out);
        let steps = s["steps"].as_u64().expect("steps");
        assert_eq!(steps, 16_000, "the whole paper run: t_end 800, dt 0.05");
        let logged = positions(&read(&out, "trajectory.csv"), "trajectory.csv");
        assert_eq!(
            logged.len() as u64,
            (steps + 1) * 16,
            "trajectory_every = 1: every step of the 16 individuals"
        );
        let seen = positions(
            &std::fs::read_to_string(&csv).expect("watch.csv"),
            "watch.csv",
        );

        // Exactly the monitor's numbers: same f64 for t, x and y (both sides print shortest
        // round-trip decimals). The vx, vy of a state sample belong to the round before, so
        // the script does not print them.
        for (key, got) in &seen {
            let want = logged
                .get(key)
                .unwrap_or_else(|| panic!("watch.py printed {key:?}, which is no logged step"));
            assert_eq!(
                got.map(f64::to_bits),
                want.map(f64::to_bits),
                "{key:?}: watch.py (t, x, y) = {got:?}, trajectory.csv has {want:?}"
            );
        }
        // Whole samples only: every (step, swarm) it printed has all 8 individuals.
        let mut per_sample: HashMap<(u64, &str), usize> = HashMap::new();
        for (step, swarm, _) in seen.keys() {
            *per_sample.entry((*step, swarm.as_str())).or_default() += 1;
        }
        assert!(
            per_sample.values().all(|&n| n == 8),
            "incomplete samples: {:?}",
            per_sample
                .iter()
                .filter(|(_, n)| **n != 8)
                .collect::<Vec<_>>()
        );
        // What is reliable. The watcher is not part of the lockstep: it polls every few ms,
        // each of its subscribers queues the last window + 2 = 18 rounds (4.5 RK4 steps), and
        // older ones are overwritten. It always gets the end: the final 18 rounds stay queued,
        // and readable after the agents exit, because it subscribed before they started. In
        // between it gets some steps of every sweep; a sweep every few ms over a run of at
        // least a few seconds gives hundreds of steps, so 20 is far below what any machine
        // delivers (about 1,300 of 16,001 here, idle).
        for swarm in ["red", "blue"] {
            assert!(
                per_sample.contains_key(&(steps, swarm)),
                "the final step of {swarm} is missing"
            );
        }
        let distinct: BTreeSet<u64> = seen.keys().map(|k| k.0).collect();
        assert!(
            distinct.len() >= 20,
            "watch.py saw only {} distinct steps: {distinct:?}",
            distinct.len()
        );
    });
}
