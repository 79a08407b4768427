//! Nothing of a dead run survives the next command (`docs/design.md` §7.1, *Clean-up*): a
//! world killed with SIGKILL, alone or with its children, and children that the world's stop
//! ladder had to kill leave their iceoryx2 files and their run registry entry behind; the
//! cleaner — `lbcs-world clean`, and every `lbcs-world run` before its own run — removes them,
//! and never touches a run that is alive. Each test has its own run registry
//! (`LBCS_RUNTIME_DIR`) besides its own iceoryx2 prefixes.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lbcs::transport::leftovers::{NODES, files_with_prefix, leftovers};
use lbcs::transport::prefix_for;
use lbcs_tests::{Isolated, isolated, output, read, scenario_file, summary, world};

const REGISTRY: &str = "LBCS_RUNTIME_DIR";

/// Logs that a run must share byte for byte with the reference of its scenario.
const LOGS: [&str; 4] = [
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "clearance.csv",
];

/// `lbcs-world` with `args`, with its run registry in `registry`.
fn world_in(registry: &Path, args: &[&str]) -> Command {
    let mut c = world(args);
    c.env(REGISTRY, registry);
    c
}

/// `lbcs-world clean` (with `extra`) on `registry`: its exit code and stdout.
fn clean(registry: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let o = output(world_in(registry, &[&["clean"][..], extra].concat()));
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

/// `lbcs-world reference` into the scratch directory `name`.
fn reference(iso: &Isolated, name: &str, args: &[&str]) -> PathBuf {
    let out = iso.scratch.join(name);
    let o = output(world(
        &[
            &["reference", "--out", out.to_str().unwrap(), "-q"][..],
            args,
        ]
        .concat(),
    ));
    // A shortened run does not arrive: exit 1.
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "reference {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// Starts `lbcs-world run` of run `run_id` into `out` (killed if the test fails); its stderr
/// goes to `out`'s sibling `<run_id>.log`. Returns the world's pid.
fn start_run(iso: &Isolated, registry: &Path, run_id: &str, out: &Path, extra: &[&str]) -> u32 {
    let log = std::fs::File::create(iso.scratch.join(&format!("{run_id}.log"))).expect("log");
    let mut cmd = world_in(
        registry,
        &[
            &["run", "--out", out.to_str().unwrap(), "--run-id", run_id][..],
            extra,
        ]
        .concat(),
    );
    cmd.stdout(Stdio::null()).stderr(log);
    iso.spawn(cmd)
}

/// Polls every `period`, up to a minute, until `done` holds.
fn wait_until(what: &str, period: Duration, mut done: impl FnMut() -> bool) {
    let until = Instant::now() + Duration::from_secs(60);
    while !done() {
        assert!(Instant::now() < until, "timed out waiting until {what}");
        std::thread::sleep(period);
    }
}

const POLL: Duration = Duration::from_millis(10);

/// Waits until the monitor has logged `rows` steps of the run in `out`: the run is under way.
fn wait_for_rows(out: &Path, rows: usize) {
    wait_until("the run logs steps", POLL, || {
        std::fs::read_to_string(out.join("lyapunov.csv")).is_ok_and(|t| t.lines().count() > rows)
    });
}

/// The agents and the monitor of run `run_id` (their command lines say `--run <run_id>`).
fn children_of(run_id: &str) -> Vec<u32> {
    let needle = format!("\0--run\0{run_id}\0");
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        if String::from_utf8_lossy(&cmdline).contains(&needle) && !exited(pid) {
            pids.push(pid);
        }
    }
    pids
}

/// Whether process `pid` has exited (gone, or a zombie nobody reaped yet).
fn exited(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => true,
    }
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill has no memory-safety preconditions.
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

fn sorted(mut files: Vec<PathBuf>) -> Vec<PathBuf> {
    files.sort();
    files
}

fn entry_of(registry: &Path, run_id: &str) -> PathBuf {
    registry.join(format!("{run_id}.json"))
}

/// The case: `kill -9` of the world mid-run. Its children stop by themselves in order
/// (the orphan guard sends them SIGTERM), taking their ports and nodes with them; what is left
/// — the domain's management segment and the registry entry — goes with the next run, which
/// is the reference's, bit for bit.
#[test]
fn a_world_killed_mid_run_leaves_nothing_once_the_next_run_starts() {
    isolated("clean-killed-world", |iso| {
        let registry = iso.scratch.join("registry");
        let dead = iso.sub_run("killed");
        let dead_prefix = prefix_for(&dead, None);
        let killed_out = iso.scratch.join("killed");
        // The paper scenario to t = 800: 16,000 steps, far from over when it is killed.
        let world_pid = start_run(iso, &registry, &dead, &killed_out, &[]);
        wait_for_rows(&killed_out, 50);
        let children = children_of(&dead);
        assert_eq!(
            children.len(),
            3,
            "two agents and the monitor: {children:?}"
        );
        signal(world_pid, libc::SIGKILL);
        iso.wait(world_pid, Duration::from_secs(10));
        let died = Instant::now();
        while !children.iter().all(|&p| exited(p)) {
            assert!(
                died.elapsed() < Duration::from_secs(2),
                "children outlived the world"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        // They stopped as from a lost world, in order: the monitor wrote its summary, and
        // only iceoryx2's management segment of the domain is left.
        let s = summary(&killed_out);
        assert_eq!(s["verdict"], "faulted");
        assert_eq!(s["reason"], "the world disappeared");
        assert_eq!(leftovers(&dead_prefix), Vec::<PathBuf>::new());
        assert!(entry_of(&registry, &dead).exists(), "the entry is left");

        let scenario = scenario_file("three-swarms-obstacle.toml");
        let scenario = scenario.to_str().unwrap();
        let reference = reference(iso, "reference", &[scenario, "--t-end", "2"]);
        let next_out = iso.scratch.join("next");
        let next = iso.sub_run("next");
        let o = output(world_in(
            &registry,
            &[
                "run",
                scenario,
                "--t-end",
                "2",
                "--out",
                next_out.to_str().unwrap(),
                "--run-id",
                &next,
            ],
        ));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "not arrived by t = 2: {stderr}");
        assert!(
            stderr.contains(&format!("cleaned up after run {dead} ({dead_prefix})")),
            "{stderr}"
        );
        assert_eq!(files_with_prefix(&dead_prefix), Vec::<PathBuf>::new());
        assert!(!entry_of(&registry, &dead).exists(), "the entry went too");
        for f in LOGS.iter().chain(&["events.jsonl", "scenario.toml"]) {
            assert!(
                read(&reference, f) == read(&next_out, f),
                "{f} of the next run differs from the reference"
            );
        }
        assert_eq!(
            summary(&next_out)["verdict"],
            summary(&reference)["verdict"]
        );
    });
}

/// A whole run killed at once (SIGKILL to every process of it, as an out-of-memory killer
/// might) leaves everything: `clean --dry-run` lists it and changes nothing, `clean` removes
/// it and says so, and then there is nothing to clean.
#[test]
fn clean_lists_a_dead_run_on_a_dry_run_and_then_removes_it() {
    isolated("clean-dry-run", |iso| {
        let registry = iso.scratch.join("registry");
        let out = iso.scratch.join("run");
        let world_pid = start_run(iso, &registry, &iso.run_id, &out, &[]);
        wait_for_rows(&out, 50);
        // Stopped first, the world cannot notice its children die and restart them.
        signal(world_pid, libc::SIGSTOP);
        let children = children_of(&iso.run_id);
        assert_eq!(children.len(), 3, "{children:?}");
        for &p in &children {
            signal(p, libc::SIGKILL);
        }
        wait_until("the children are gone", POLL, || {
            children.iter().all(|&p| exited(p))
        });
        signal(world_pid, libc::SIGKILL);
        iso.wait(world_pid, Duration::from_secs(10));
        let files = sorted(files_with_prefix(&iso.prefix));
        assert!(files.len() >= 20, "the run left its files: {files:?}");
        let bytes: u64 = files
            .iter()
            .map(|f| f.symlink_metadata().map_or(0, |m| m.len()))
            .sum();
        let entry = entry_of(&registry, &iso.run_id);
        assert!(entry.exists());
        let node_dirs: Vec<&Path> = files
            .iter()
            .filter_map(|f| f.parent())
            .filter(|d| d.parent() == Some(Path::new(NODES)))
            .collect();
        assert!(
            !node_dirs.is_empty(),
            "the run's nodes left their directories"
        );

        let (code, text) = clean(&registry, &["--dry-run"]);
        assert_eq!(code, Some(0), "{text}");
        let line = format!(
            "would remove run {} ({}): {} files, {bytes} bytes, and its registry entry\n",
            iso.run_id,
            iso.prefix,
            files.len()
        );
        assert!(text.contains(&line), "{text}");
        assert!(text.contains("(dry run: nothing was changed)"), "{text}");
        assert_eq!(sorted(files_with_prefix(&iso.prefix)), files, "a dry run");
        assert!(entry.exists(), "a dry run keeps the entry");

        let (code, text) = clean(&registry, &[]);
        assert_eq!(code, Some(0), "{text}");
        assert!(
            text.contains(&line.replacen("would remove", "removed", 1)),
            "{text}"
        );
        assert!(text.contains("total: removed "), "{text}");
        assert_eq!(files_with_prefix(&iso.prefix), Vec::<PathBuf>::new());
        assert!(!entry.exists());
        for dir in node_dirs {
            assert!(!dir.exists(), "{} is left, empty", dir.display());
        }

        let (code, text) = clean(&registry, &[]);
        assert_eq!(code, Some(0));
        assert!(text.starts_with("nothing to clean: "), "{text}");
    });
}

/// `clean` while a run goes — once with the run's own registry, which lists it as alive, once
/// with another, where only its domain shows — leaves it untouched: it finishes as the
/// reference does.
#[test]
fn a_live_run_survives_clean_untouched() {
    isolated("clean-live", |iso| {
        let reference = reference(iso, "reference", &["--t-end", "20"]);
        let registry = iso.scratch.join("registry");
        let elsewhere = iso.scratch.join("another-registry");
        let out = iso.scratch.join("run");
        // A delay of red's publish at step 100 holds the run for 1.5 s (less than the stall
        // deadline): it is still going after both cleans.
        let world_pid = start_run(
            iso,
            &registry,
            &iso.run_id,
            &out,
            &[
                "--t-end",
                "20",
                "--fault",
                "delay agent:red at_step=100 duration_ms=1500",
            ],
        );
        // Once the run is registered it is starting up; once it logs steps it is under way.
        wait_until("the run is registered", POLL, || {
            entry_of(&registry, &iso.run_id).exists()
        });
        for cleaning in [&registry, &elsewhere] {
            let (code, text) = clean(cleaning, &[]);
            assert_eq!(code, Some(0), "{text}");
            // Other tests' dead runs may be cleaned here; never this one.
            assert!(
                !text.contains(&format!("run {} (", iso.run_id)) && !text.contains(&iso.prefix),
                "{text}"
            );
            wait_for_rows(&out, 20);
        }
        assert!(
            iso.wait_timeout(world_pid, Duration::ZERO).is_none(),
            "the run was still going"
        );
        let status = iso.wait(world_pid, Duration::from_secs(60));
        assert_eq!(
            status.code(),
            Some(1),
            "not arrived by t = 20:\n{}",
            read(&iso.scratch.path, &format!("{}.log", iso.run_id))
        );
        for f in LOGS {
            assert!(read(&reference, f) == read(&out, f), "{f} differs");
        }
        assert_eq!(summary(&out)["verdict"], summary(&reference)["verdict"]);
        assert_eq!(files_with_prefix(&iso.prefix), Vec::<PathBuf>::new());
    });
}

/// A start-up that stalls — an agent that never connects (stopped at once) and a monitor stopped
/// once it has its node — ends on the stop ladder's SIGKILL; the world then removes what they
/// left in its domain, and nothing of the run stays, not even the management segment.
#[test]
fn a_start_up_timeout_whose_ladder_kills_the_children_leaves_nothing() {
    isolated("clean-ladder", |iso| {
        let paper = std::fs::read_to_string(scenario_file("paper.toml")).expect("paper.toml");
        let stalling = paper.replace("startup_timeout_ms = 5000", "startup_timeout_ms = 300");
        assert_ne!(paper, stalling, "paper.toml sets startup_timeout_ms = 5000");
        let scenario = iso.scratch.file("stall.toml", &stalling);
        let registry = iso.scratch.join("registry");
        let out = iso.scratch.join("run");
        let world_pid = start_run(
            iso,
            &registry,
            &iso.run_id,
            &out,
            &[scenario.to_str().unwrap()],
        );
        let red = format!("\0--run\0{}\0--swarm\0red\0", iso.run_id);
        let mut red_pid = None;
        let mut monitor_stopped = false;
        // Polled often: red must not get far enough to connect.
        let often = Duration::from_millis(1);
        wait_until(
            "agent red is stopped and the monitor has its node",
            often,
            || {
                if red_pid.is_none() {
                    red_pid = process_with(&red);
                    red_pid.inspect(|&p| signal(p, libc::SIGSTOP));
                }
                if !monitor_stopped && node_named(&iso.prefix, "lbcs-monitor") {
                    let monitor = process_with(&format!("lbcs-monitor\0--run\0{}\0", iso.run_id));
                    monitor.inspect(|&p| signal(p, libc::SIGSTOP));
                    monitor_stopped = monitor.is_some();
                }
                red_pid.is_some() && monitor_stopped
            },
        );
        let status = iso.wait(world_pid, Duration::from_secs(30));
        let log = read(&iso.scratch.path, &format!("{}.log", iso.run_id));
        assert_eq!(status.code(), Some(3), "{log}");
        assert!(
            log.contains("did not all connect") && log.contains("agent `red`"),
            "{log}"
        );
        assert!(log.contains("SIGKILL"), "the ladder had to kill: {log}");
        assert_eq!(files_with_prefix(&iso.prefix), Vec::<PathBuf>::new());
        assert!(!entry_of(&registry, &iso.run_id).exists());
    });
}

/// The pid of a live process whose command line (NUL-separated) contains `needle`.
fn process_with(needle: &str) -> Option<u32> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<u32>().ok())
        .find(|&pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            String::from_utf8_lossy(&cmdline).contains(needle) && !exited(pid)
        })
}

/// Whether a node named `name` has written its details in the domain `prefix`.
fn node_named(prefix: &str, name: &str) -> bool {
    let details = format!("{prefix}node.details");
    let line = format!("name = \"{name}\"");
    std::fs::read_dir(NODES)
        .into_iter()
        .flatten()
        .flatten()
        .any(|e| std::fs::read_to_string(e.path().join(&details)).is_ok_and(|t| t.contains(&line)))
}
