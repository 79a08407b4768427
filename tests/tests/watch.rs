//! `lbcs-monitor watch`: lists the runs in progress and follows one read-only, without
//! changing its results.

use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use lbcs_tests::{NoSpawnWorld, bin, command, isolated, output, read, world};

const REGISTRY: &str = "LBCS_RUNTIME_DIR";

fn watch(registry: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(bin("lbcs-monitor"));
    c.arg("watch").args(args).env(REGISTRY, registry);
    c
}

fn stdout_of(cmd: Command) -> (Option<i32>, String, String) {
    let o = output(cmd);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn watch_lists_runs_and_follows_one_without_changing_it() {
    isolated("watch", |iso| {
        let registry = iso.scratch.join("runtime");
        let (code, text, _) = stdout_of(watch(&registry, &[]));
        assert_eq!(code, Some(0));
        assert!(text.contains("no runs in progress"), "{text}");

        let reference = iso.scratch.join("reference");
        let o = output(world(&[
            "reference",
            "--t-end",
            "100",
            "--out",
            reference.to_str().unwrap(),
            "-q",
        ]));
        assert_eq!(o.status.code(), Some(1), "not arrived by t = 100");

        let out = iso.scratch.join("run");
        let NoSpawnWorld { pid, commands } =
            iso.no_spawn_world(&out, 2, &["--t-end", "100"], &[(REGISTRY, &registry)]);

        // The world is waiting for its processes: it is listed.
        let (code, text, _) = stdout_of(watch(&registry, &[]));
        assert_eq!(code, Some(0));
        let row = text
            .lines()
            .find(|l| l.starts_with(&iso.run_id))
            .unwrap_or_else(|| panic!("run listed: {text}"));
        assert!(row.contains(&pid.to_string()), "{row}");
        assert!(row.contains(out.to_str().unwrap()), "{row}");

        // One status line, then exit.
        let (code, text, _) = stdout_of(watch(&registry, &[&iso.run_id, "--once"]));
        assert_eq!(code, Some(0));
        assert!(text.starts_with("[joining]"), "{text}");
        assert!(text.contains("rounds red — blue —"), "{text}");

        // Follow the run from before its start to its end.
        let mut follower = watch(&registry, &[&iso.run_id, "--interval-ms", "10"]);
        follower.stdout(Stdio::piped()).stderr(Stdio::null());
        let mut child = follower.spawn().expect("spawn watch");
        let mut lines = std::io::BufReader::new(child.stdout.take().expect("stdout")).lines();
        iso.adopt(child);
        let first = lines.next().expect("a status line").expect("utf8");
        assert!(first.starts_with("[joining]"), "{first}");
        let pids: Vec<u32> = commands.iter().map(|c| iso.spawn(command(c))).collect();
        let seen: Vec<String> = lines.map(|l| l.expect("utf8")).collect();
        assert_eq!(
            seen.last().map(String::as_str),
            Some(format!("run {} finished", iso.run_id).as_str()),
            "{seen:?}"
        );
        let last_status = &seen[seen.len() - 2];
        assert!(
            last_status.starts_with("[stopped] t 100.00/100"),
            "{last_status}"
        );
        assert!(
            last_status.contains("rounds red 8000 blue 8000/8000"),
            "{last_status}"
        );
        assert!(last_status.contains("min gap "), "{last_status}");

        assert_eq!(iso.wait(pid, Duration::from_secs(60)).code(), Some(1));
        for p in pids {
            assert_eq!(iso.wait(p, Duration::from_secs(10)).code(), Some(0));
        }
        for f in [
            "lyapunov.csv",
            "swarms.csv",
            "trajectory.csv",
            "events.jsonl",
        ] {
            assert!(
                read(&reference, f) == read(&out, f),
                "{f} differs from the reference"
            );
        }

        // Over: no longer listed, and attaching says so.
        let (code, text, _) = stdout_of(watch(&registry, &[]));
        assert_eq!(code, Some(0));
        assert!(text.contains("no runs in progress"), "{text}");
        let (code, _, err) =
            stdout_of(watch(&registry, &[&iso.run_id, "--join-timeout-ms", "200"]));
        assert_eq!(code, Some(2), "{err}");
        assert!(
            err.contains(&format!("no run `{}` is in progress", iso.run_id)),
            "{err}"
        );
    });
}

#[test]
fn a_killed_world_is_not_listed() {
    isolated("watchstale", |iso| {
        let registry = iso.scratch.join("runtime");
        let out = iso.scratch.join("run");
        let w = iso.no_spawn_world(&out, 2, &[], &[(REGISTRY, &registry)]);
        let (_, text, _) = stdout_of(watch(&registry, &[]));
        assert!(text.contains(&iso.run_id), "{text}");
        // SAFETY: kill with a pid this test started.
        assert_eq!(unsafe { libc::kill(w.pid as i32, libc::SIGKILL) }, 0);
        iso.wait(w.pid, Duration::from_secs(10));
        let killed_world_files = lbcs::transport::leftovers::files_with_prefix(&iso.prefix);
        assert!(
            killed_world_files
                .iter()
                .any(|p| p.starts_with(lbcs::transport::leftovers::NODES)),
            "the killed world left its node files: {killed_world_files:?}"
        );
        let (_, text, stderr) = stdout_of(watch(&registry, &[]));
        assert!(text.contains("no runs in progress"), "{text}");
        // The watcher cleaned up after the dead run: its entry and its whole domain, the
        // killed world's node directory included.
        assert!(
            stderr.contains(&format!("cleaned up after run {} (", iso.run_id)),
            "{stderr}"
        );
        let left: Vec<_> = std::fs::read_dir(&registry)
            .expect("registry")
            .flatten()
            .collect();
        assert!(left.is_empty(), "stale entry removed: {left:?}");
        let left = lbcs::transport::leftovers::files_with_prefix(&iso.prefix);
        assert!(left.is_empty(), "the dead run's domain is left: {left:?}");
    });
}
