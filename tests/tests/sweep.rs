//! `lbcs-world sweep` with the real binaries: a sweep's rows are the standalone runs of the
//! same parameters, merged shards are the unsharded sweep, an interrupted sweep resumes with
//! every run exactly once, chaos twins are identical, bad keys are refused before anything
//! runs, and nothing is left in shared memory (every run id of every sweep is checked).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};

use lbcs_tests::{Isolated, isolated, output, read, summary, world};

/// Short paper runs (100 rk4 steps) whose swarms count as arrived (target disks of radius
/// 100), so that their verdicts are ok.
const SHORT: [&str; 4] = [
    "--set",
    "time.t_end=5",
    "--set",
    "swarm.*.target.radius=100",
];

/// A sweep's table: header and rows, split at commas (no field of these sweeps holds one).
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn read(dir: &Path) -> Table {
        let text = read(dir, "sweep.csv");
        let mut lines = text
            .lines()
            .map(|l| l.split(',').map(str::to_string).collect());
        Table {
            header: lines.next().expect("a header"),
            rows: lines.collect(),
        }
    }

    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }

    fn column(&self, name: &str) -> Vec<String> {
        let c = self.col(name);
        self.rows.iter().map(|r| r[c].clone()).collect()
    }

    /// The rows without the one column a run cannot repeat: its wall time.
    fn without_wall_time(&self) -> Vec<Vec<String>> {
        let c = self.col("wall_s");
        self.rows
            .iter()
            .map(|r| {
                let mut r = r.clone();
                r.remove(c);
                r
            })
            .collect()
    }
}

/// `lbcs-world sweep` into `iso`'s scratch directory `name`, with run ids `<test>-<name>-N`
/// (each registered, so that the test checks that nothing of any is left behind).
fn sweep(iso: &Isolated, name: &str, points: usize, args: &[&str]) -> (PathBuf, Output) {
    let (out, cmd_args) = sweep_args(iso, name, points, args);
    let o = output(world(
        &cmd_args.iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    (out, o)
}

fn sweep_args(iso: &Isolated, name: &str, points: usize, args: &[&str]) -> (PathBuf, Vec<String>) {
    let out = iso.scratch.join(name);
    let base = iso.sub_run(name);
    for i in 0..points {
        iso.sub_run(&format!("{name}-{i}"));
        iso.sub_run(&format!("{name}-{i}-chaos"));
    }
    let mut all: Vec<String> = ["sweep", "--out", out.to_str().unwrap(), "--run-id", &base]
        .iter()
        .map(|s| s.to_string())
        .collect();
    all.extend(args.iter().map(|s| s.to_string()));
    (out, all)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The paper scenario with the values of one row of the 2 × 2 sweep, written out by hand.
fn paper_with(alpha: &str, red_beta: &str) -> String {
    let paper = lbcs::scenario::PAPER_TOML
        .replace("t_end = 800.0", "t_end = 5.0")
        .replace("radius = 0.5 }", "radius = 100.0 }")
        .replace("alpha = 50.0", &format!("alpha = {alpha}"));
    // Red is the first swarm: its gains come first.
    paper.replacen("beta = 10.0", &format!("beta = {red_beta}"), 1)
}

#[test]
fn a_two_by_two_sweep_gives_the_rows_of_standalone_runs() {
    isolated("sweep-grid", |iso| {
        let mut args = vec![
            "--set",
            "swarm.*.gains.alpha=25,50",
            "--set",
            "swarm.red.gains.beta=5,10",
        ];
        args.extend(SHORT);
        let (out, o) = sweep(iso, "grid", 4, &args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let t = Table::read(&out);
        assert_eq!(t.column("index"), ["0", "1", "2", "3"]);
        assert_eq!(
            t.column("swarm.*.gains.alpha"),
            ["25.0", "25.0", "50.0", "50.0"]
        );
        assert_eq!(
            t.column("swarm.red.gains.beta"),
            ["5.0", "10.0", "5.0", "10.0"]
        );
        assert!(out.join("sweep.png").is_file(), "two keys: a heat map");
        for (i, row) in t.rows.iter().enumerate() {
            let (alpha, beta) = (
                &row[t.col("swarm.*.gains.alpha")],
                &row[t.col("swarm.red.gains.beta")],
            );
            let file = iso
                .scratch
                .file(&format!("alone-{i}.toml"), &paper_with(alpha, beta));
            let alone = iso.scratch.join(&format!("alone-{i}"));
            let run_id = iso.sub_run(&format!("alone-{i}"));
            let a = output(world(&[
                "run",
                file.to_str().unwrap(),
                "--out",
                alone.to_str().unwrap(),
                "--run-id",
                &run_id,
            ]));
            assert_eq!(a.status.code(), Some(0), "{}", stderr(&a));
            let s = summary(&alone);
            assert_eq!(
                row[t.col("verdict")],
                s["verdict"].as_str().unwrap(),
                "row {i}"
            );
            let l_final: f64 = row[t.col("L_final")].parse().unwrap();
            assert_eq!(
                l_final.to_bits(),
                s["L_final"].as_f64().unwrap().to_bits(),
                "row {i}"
            );
            assert_eq!(row[t.col("exit_code")], "0");
            // The run directory is a normal one: its resolved scenario is the standalone run's.
            let dir = out.join("runs").join(&row[t.col("run")]);
            assert_eq!(
                read(&dir, "scenario.toml"),
                read(&alone, "scenario.toml"),
                "row {i}"
            );
        }
    });
}

#[test]
fn two_shards_merged_are_the_unsharded_sweep_row_for_row() {
    isolated("sweep-shards", |iso| {
        let mut args = vec!["--set", "swarm.*.gains.alpha=25,50", "--seeds", "1..=3"];
        args.extend(SHORT);
        let (whole, o) = sweep(iso, "whole", 6, &args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let mut shards = Vec::new();
        for (i, share) in ["1/2", "2/2"].iter().enumerate() {
            let mut a = args.clone();
            a.extend(["--shard", share, "--jobs", "1"]);
            let (dir, o) = sweep(iso, &format!("shard{i}"), 6, &a);
            assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
            assert_eq!(
                Table::read(&dir).rows.len(),
                3,
                "shard {share}: every other point"
            );
            shards.push(dir);
        }
        let merged = iso.scratch.join("merged");
        let o = output(world(&[
            "sweep",
            "merge",
            shards[0].to_str().unwrap(),
            shards[1].to_str().unwrap(),
            "--out",
            merged.to_str().unwrap(),
        ]));
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let (w, m) = (Table::read(&whole), Table::read(&merged));
        assert_eq!(m.header, w.header);
        assert_eq!(m.rows.len(), 6);
        assert_eq!(m.without_wall_time(), w.without_wall_time());
        assert!(merged.join("sweep.png").is_file());
        // A shard of another sweep is refused.
        let (other, o) = sweep(
            iso,
            "other",
            2,
            &["--set", "time.t_end=5,10", "--shard", "1/2"],
        );
        assert_eq!(
            o.status.code(),
            Some(1),
            "not arrived: verdict failed; {}",
            stderr(&o)
        );
        let o = output(world(&[
            "sweep",
            "merge",
            shards[0].to_str().unwrap(),
            other.to_str().unwrap(),
            "--out",
            iso.scratch.join("refused").to_str().unwrap(),
        ]));
        assert_eq!(o.status.code(), Some(2));
        assert!(
            stderr(&o).contains("shards of different sweeps"),
            "{}",
            stderr(&o)
        );
    });
}

#[test]
fn a_sweep_interrupted_mid_way_resumes_with_every_run_exactly_once() {
    isolated("sweep-resume", |iso| {
        // Six runs of 6,000 steps, two at a time: about a second each here.
        let args = [
            "--set",
            "swarm.*.gains.alpha=25,50,75,100,125,150",
            "--set",
            "time.t_end=300",
            "--set",
            "swarm.*.target.radius=100",
            "--jobs",
            "2",
        ];
        let (out, cmd_args) = sweep_args(iso, "resume", 6, &args);
        let mut cmd = world(&cmd_args.iter().map(String::as_str).collect::<Vec<_>>());
        cmd.stderr(Stdio::piped()).stdout(Stdio::null());
        let mut child = cmd.spawn().expect("spawn sweep");
        let pid = child.id();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        // Once the first run finished, interrupt the sweep, with others still to run.
        let first = lines
            .by_ref()
            .map_while(Result::ok)
            .find(|l| l.contains("(exit 0)"))
            .expect("a run finishes");
        // SAFETY: kill on our own child.
        unsafe {
            libc::kill(pid as i32, libc::SIGINT);
        }
        let rest: Vec<String> = lines.map_while(Result::ok).collect();
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(130), "{first}\n{}", rest.join("\n"));
        let before = Table::read(&out);
        assert!(
            !before.rows.is_empty() && before.rows.len() < 6,
            "interrupted mid-way: {} rows\n{}",
            before.rows.len(),
            rest.join("\n")
        );
        let (_, o) = sweep(iso, "resume", 6, &[&args[..], &["--resume"]].concat());
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let after = Table::read(&out);
        assert_eq!(
            after.column("index"),
            ["0", "1", "2", "3", "4", "5"],
            "each once"
        );
        // The runs finished before the interrupt were not run again: their rows, wall time
        // included, are the same.
        for row in &before.rows {
            assert!(after.rows.contains(row), "{row:?} kept as it was");
        }
        let skipped = format!("{} runs in", 6 - before.rows.len());
        assert!(stderr(&o).contains(&skipped), "{}", stderr(&o));
        // Resuming a finished sweep runs nothing and changes nothing.
        let (_, o) = sweep(iso, "resume", 6, &[&args[..], &["--resume"]].concat());
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        assert!(stderr(&o).contains("0 runs in"), "{}", stderr(&o));
        assert_eq!(Table::read(&out).rows, after.rows);
    });
}

#[test]
fn a_chaos_campaign_of_six_runs_is_identical_to_its_fault_free_twins() {
    isolated("sweep-chaos", |iso| {
        let mut args = vec!["--set", "swarm.*.gains.alpha=25,50,100", "--chaos", "2"];
        args.extend(SHORT);
        let (out, o) = sweep(iso, "chaos", 3, &args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let t = Table::read(&out);
        assert_eq!(t.rows.len(), 3, "three points, six runs");
        assert_eq!(t.column("identical"), ["true"; 3]);
        assert_eq!(t.column("chaos_faults"), ["2"; 3], "every twin was faulted");
        assert_eq!(t.column("faults"), ["0"; 3], "the plain runs were not");
        for row in &t.rows {
            let twin = out
                .join("runs")
                .join(format!("{}-chaos", row[t.col("run")]));
            assert_eq!(summary(&twin)["faults"], 2);
        }
    });
}

#[test]
fn bad_keys_and_flags_exit_2_naming_them_before_any_run() {
    isolated("sweep-bad", |iso| {
        let cases: [(&[&str], &str); 10] = [
            (&["--set", "time.dtt=0.1"], "key `time.dtt`"),
            (
                &["--set", "swarm.green.count=2"],
                "no element named `green`",
            ),
            (
                &["--set", "swarm.blue.count=2.5"],
                "`2.5` is not an integer",
            ),
            (&["--set", "obstacle.0.radius=1"], "key `obstacle.0.radius`"),
            (&["--set", "swarm.*.gains.mu=0.001,-1"], "swarm[0].gains.mu"),
            (&["--set", "time.dt"], "has no `=`"),
            (&["--shard", "0/2"], "counted from 1"),
            (&["--seeds", "5..2"], "--seeds"),
            (&["--jobs", "0"], "--jobs"),
            (&["--chaos", "0"], "--chaos"),
        ];
        for (i, (args, names)) in cases.iter().enumerate() {
            let (out, o) = sweep(iso, &format!("bad{i}"), 0, args);
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains(names), "{args:?}: {err}");
            assert!(err.contains("fix:"), "{args:?}: {err}");
            assert!(!err.contains("panicked"), "{err}");
            assert!(!out.join("runs").exists(), "{args:?}: nothing ran");
        }
        // A different sweep in the same directory is refused, resumed or not.
        let (out, o) = sweep(iso, "first", 1, &SHORT);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        for extra in [&[][..], &["--resume"][..]] {
            let o = output(world(
                &[
                    &[
                        "sweep",
                        "--out",
                        out.to_str().unwrap(),
                        "--set",
                        "time.t_end=10",
                    ][..],
                    extra,
                ]
                .concat(),
            ));
            assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
            assert!(stderr(&o).contains("holds another sweep"), "{}", stderr(&o));
        }
        let o = output(world(&[
            "sweep",
            "merge",
            iso.scratch.path.to_str().unwrap(),
            "--out",
            "x",
        ]));
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("holds no sweep.json"), "{}", stderr(&o));
    });
}

#[test]
fn keys_reach_tables_added_to_the_schema_such_as_links() {
    isolated("sweep-links", |iso| {
        let linked = format!("{}\n[[link]]\ndelay_ms = 0.0\n", lbcs::scenario::PAPER_TOML);
        let file = iso.scratch.file("linked.toml", &linked);
        let mut args = vec![file.to_str().unwrap(), "--set", "link.*.delay_ms=0,2"];
        args.extend(SHORT);
        let (out, o) = sweep(iso, "links", 2, &args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        let t = Table::read(&out);
        assert_eq!(t.column("link.*.delay_ms"), ["0.0", "2.0"]);
        let run = out.join("runs").join(&t.column("run")[1]);
        assert!(read(&run, "scenario.toml").contains("delay_ms = 2.0"));
        // A delay is wall time only: the lockstep results are the same.
        assert_eq!(t.column("L_final")[0], t.column("L_final")[1]);
    });
}
