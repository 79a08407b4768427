//! The Rust example `examples/rust/` (a read-only watcher a user can copy) against a live
//! distributed run: the centroids it prints are exactly the ones the monitor logs.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::Duration;

use lbcs_tests::{bin, isolated, read};

/// Generous limits that only guard against a deadlock; nothing here measures time.
const RUN_LIMIT: Duration = Duration::from_secs(300);
const EXIT_LIMIT: Duration = Duration::from_secs(60);

/// `(step, swarm) -> (cx, cy)` of a CSV with the columns `step`, `swarm`, `cx`, `cy`.
fn centroids(text: &str, what: &str) -> HashMap<(u64, String), (f64, f64)> {
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let col = |name: &str| {
        head.iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("{what} has no column {name}: {head:?}"))
    };
    let (step, swarm, cx, cy) = (col("step"), col("swarm"), col("cx"), col("cy"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| f[i].parse::<f64>().unwrap_or_else(|e| panic!("{l}: {e}"));
            (
                (f[step].parse().expect("step"), f[swarm].to_string()),
                (num(cx), num(cy)),
            )
        })
        .collect()
}

#[test]
fn the_rust_watcher_prints_the_centroids_the_monitor_logs() {
    isolated("rustwatch", |iso| {
        let out = iso.scratch.join("run");
        // 40 RK4 steps, all of them held in the subscribers' history (window + a step + 2
        // rounds), so that the watcher sees every step however late it sweeps.
        let run = iso.no_spawn_world(&out, 2, &["--t-end", "2", "--window", "256"], &[]);
        let mut watcher = Command::new(bin("lbcs-example-watch"))
            .args(["--run", &iso.run_id, "--timeout-ms", "60000"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn lbcs-example-watch");
        let watcher_pid = watcher.id();
        let mut stdout = watcher.stdout.take().expect("stdout");
        let stderr = watcher.stderr.take().expect("stderr");
        iso.adopt(watcher);
        let printed = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stdout.read_to_string(&mut s);
            s
        });
        // It says so on stderr once it is subscribed: start the run's processes only then.
        let mut err_lines = BufReader::new(stderr).lines();
        let first = err_lines.next().and_then(Result::ok).unwrap_or_default();
        assert!(first.starts_with("watching run"), "watcher: {first}");
        let rest = std::thread::spawn(move || err_lines.map_while(Result::ok).collect::<Vec<_>>());

        let pids: Vec<u32> = run
            .commands
            .iter()
            .map(|c| iso.spawn(lbcs_tests::command(c)))
            .collect();
        // Two seconds are too short to arrive: the run finishes with the verdict failed.
        assert_eq!(iso.wait(run.pid, RUN_LIMIT).code(), Some(1), "the run");
        for pid in pids {
            assert_eq!(iso.wait(pid, EXIT_LIMIT).code(), Some(0));
        }
        let status = iso.wait(watcher_pid, EXIT_LIMIT);
        let err = rest.join().expect("stderr reader").join("\n");
        assert_eq!(status.code(), Some(0), "watcher: {err}");
        assert!(err.contains("finished"), "watcher: {err}");

        let seen = centroids(
            &printed.join().expect("stdout reader"),
            "the watcher's output",
        );
        let logged = centroids(&read(&out, "swarms.csv"), "swarms.csv");
        assert_eq!(logged.len(), 2 * 41, "swarms.csv: steps 0..=40 of 2 swarms");
        for (key, want) in &logged {
            let got = seen
                .get(key)
                .unwrap_or_else(|| panic!("the watcher missed {key:?}"));
            assert_eq!(
                (got.0.to_bits(), got.1.to_bits()),
                (want.0.to_bits(), want.1.to_bits()),
                "{key:?}: watcher {got:?}, swarms.csv {want:?}"
            );
        }
        assert_eq!(
            seen.len(),
            logged.len(),
            "the watcher printed no other step"
        );
    });
}
