//! `lbcs-world reference` and `lbcs-world eval` as a user runs them (the real binary):
//!
//! * the embedded paper scenario integrates to verdict "ok" with both swarms arrived;
//! * two runs of it give byte-identical logs (meta.json and summary.json equal up to their
//!   wall-clock fields), and the resolved scenario.toml fed back reproduces the logs;
//! * `eval` prints the keys of DESIGN §5 with the numbers of step 0 of the run;
//! * the CSV headers are exactly those of DESIGN §8;
//! * a dopri5 reference from a stiff start rejects steps and logs no step outside the domain;
//! * a fixed-step reference aborted by a violation reports the steps it actually took.

use std::path::{Path, PathBuf};
use std::process::Output;

use lbcs_tests::{Scratch, output, world};
use serde_json::Value;

/// Logs that must be byte-identical between two runs of one scenario.
const DETERMINISTIC: [&str; 5] = [
    "scenario.toml",
    "lyapunov.csv",
    "swarms.csv",
    "trajectory.csv",
    "events.jsonl",
];

/// Wall-clock fields: the only ones allowed to differ between two runs.
const META_CLOCK: [&str; 1] = ["start_time"];
const SUMMARY_CLOCK: [&str; 2] = ["wall_s", "rounds_per_s"];

/// Runs `lbcs-world reference ARGS --out run` with `dir` as working directory (a relative
/// `--out`, so that the command line and run id recorded in meta.json are the same for every
/// run) and returns the output and the run directory.
fn reference(dir: &Path, args: &[&str]) -> (Output, PathBuf) {
    std::fs::create_dir_all(dir).expect("create run parent");
    let mut cmd = world(&[&["reference"], args, &["--out", "run"]].concat());
    cmd.current_dir(dir);
    (output(cmd), dir.join("run"))
}

fn expect_exit(out: &Output, code: i32, what: &str) {
    assert_eq!(
        out.status.code(),
        Some(code),
        "{what}: exit status {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&read(path)).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}

fn without(mut v: Value, keys: &[&str]) -> Value {
    let obj = v.as_object_mut().expect("a JSON object");
    for k in keys {
        assert!(obj.remove(*k).is_some(), "missing key `{k}`");
    }
    v
}

/// A CSV file as its header and rows of fields (the files hold no quoted fields).
fn csv(path: &Path) -> (String, Vec<Vec<String>>) {
    let text = String::from_utf8(read(path)).expect("UTF-8 CSV");
    let mut lines = text.lines();
    let header = lines.next().expect("a header line").to_string();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

fn column(header: &str, name: &str) -> usize {
    header
        .split(',')
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no column `{name}` in `{header}`"))
}

/// Text of the number after `"key": ` in pretty JSON (the first occurrence), so that it can
/// be parsed with Rust's exact `f64` parser rather than serde_json's default fast path.
fn raw_number<'a>(text: &'a str, key: &str) -> &'a str {
    let pat = format!("\"{key}\": ");
    let start = text.find(&pat).unwrap_or_else(|| panic!("no key `{key}`")) + pat.len();
    let len = text[start..].find([',', '\n', '}']).expect("end of number");
    &text[start..start + len]
}

fn parse_f64(s: &str) -> f64 {
    match s {
        "inf" => f64::INFINITY,
        "-inf" => f64::NEG_INFINITY,
        _ => s
            .parse()
            .unwrap_or_else(|e| panic!("`{s}` is not a number: {e}")),
    }
}

/// The paper scenario to t = 1 only: nobody arrives, so the verdict fails and the exit code is
/// 1 (DESIGN §5) — but the logs are complete.
fn short_run(scratch: &Scratch) -> PathBuf {
    let (out, run) = reference(&scratch.join("short"), &["--t-end", "1"]);
    expect_exit(&out, 1, "lbcs-world reference --t-end 1");
    let summary = json(&run.join("summary.json"));
    assert_eq!(summary["verdict"], "failed", "summary: {summary:#}");
    assert!(
        summary["reason"]
            .as_str()
            .is_some_and(|r| r.contains("not arrived")),
        "{summary:#}"
    );
    assert_eq!(summary["violations"], 0);
    run
}

#[test]
fn paper_reference_is_ok_and_byte_identical_across_runs() {
    let scratch = Scratch::new("reference-twice");
    let (out_a, a) = reference(&scratch.join("a"), &[]);
    expect_exit(&out_a, 0, "lbcs-world reference (first run)");
    let (out_b, b) = reference(&scratch.join("b"), &[]);
    expect_exit(&out_b, 0, "lbcs-world reference (second run)");

    let summary = json(&a.join("summary.json"));
    assert_eq!(summary["verdict"], "ok", "summary: {summary:#}");
    assert_eq!(summary["steps"], 16_000);
    assert_eq!(summary["t_end"], 800.0);
    let arrived = summary["arrived"].as_object().expect("arrived: an object");
    assert_eq!(arrived.len(), 2, "two swarms: {arrived:?}");
    for name in ["red", "blue"] {
        assert_eq!(
            arrived.get(name),
            Some(&Value::Bool(true)),
            "swarm {name}: {summary:#}"
        );
        let d = summary["final_centroid_distance"][name]
            .as_f64()
            .expect("distance");
        assert!(d <= 0.5, "swarm {name} ends {d} from its target");
    }

    for file in DETERMINISTIC {
        let (x, y) = (read(&a.join(file)), read(&b.join(file)));
        assert!(
            x == y,
            "{file} differs between two runs of the same scenario"
        );
    }
    assert!(!read(&a.join("lyapunov.csv")).is_empty());
    assert_eq!(
        without(json(&a.join("meta.json")), &META_CLOCK),
        without(json(&b.join("meta.json")), &META_CLOCK),
        "meta.json differs beyond its wall-clock fields"
    );
    assert_eq!(
        without(json(&a.join("summary.json")), &SUMMARY_CLOCK),
        without(json(&b.join("summary.json")), &SUMMARY_CLOCK),
        "summary.json differs beyond its wall-clock fields"
    );
}

#[test]
fn resolved_scenario_reproduces_the_run() {
    let scratch = Scratch::new("reference-resolved");
    // The embedded scenario as is, and with command-line overrides (which the resolved file
    // must carry: it is passed back without them). The short dopri5 run does not arrive: exit 1.
    let cases: [(&str, &[&str], i32); 2] = [
        ("plain", &[], 0),
        (
            "overridden",
            &["--integrator", "dopri5", "--dt", "0.1", "--t-end", "60"],
            1,
        ),
    ];
    for (label, flags, code) in cases {
        let (out, first) = reference(&scratch.join(label), flags);
        expect_exit(&out, code, &format!("lbcs-world reference {flags:?}"));
        let resolved = first.join("scenario.toml");
        let text = String::from_utf8(read(&resolved)).expect("UTF-8 scenario");
        assert!(
            text.contains("positions"),
            "{label}: the resolved scenario must spell out the start positions"
        );
        assert!(
            !text.contains("box"),
            "{label}: the resolved scenario must not sample again"
        );

        let again_dir = scratch.join(&format!("{label}-again"));
        let (out, again) = reference(&again_dir, &[resolved.to_str().expect("UTF-8 path")]);
        expect_exit(
            &out,
            code,
            &format!("lbcs-world reference <{label} scenario.toml>"),
        );
        for file in DETERMINISTIC {
            let (x, y) = (read(&first.join(file)), read(&again.join(file)));
            assert!(
                x == y,
                "{label}: {file}: the resolved scenario did not reproduce the run"
            );
        }
    }
}

#[test]
fn csv_headers_are_the_design_contract() {
    let scratch = Scratch::new("reference-headers");
    let run = short_run(&scratch);
    for (file, header) in [
        ("lyapunov.csv", "step,t,L,min_q,min_w,min_o,max_speed"),
        ("swarms.csv", "step,t,swarm,cx,cy,target_distance,T"),
        ("trajectory.csv", "step,t,swarm,id,x,y,vx,vy"),
    ] {
        let text = String::from_utf8(read(&run.join(file))).expect("UTF-8");
        assert_eq!(text.lines().next(), Some(header), "{file}: header");
    }
    // Every step is logged once: t = 1 at dt = 0.05 is steps 0..=20.
    let (_, rows) = csv(&run.join("lyapunov.csv"));
    let steps: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    let want: Vec<String> = (0..=20).map(|s| s.to_string()).collect();
    assert_eq!(steps, want);
}

#[test]
fn eval_prints_the_design_keys_and_the_numbers_of_step_0() {
    let scratch = Scratch::new("reference-eval");
    let out = output(world(&["eval"]));
    expect_exit(&out, 0, "lbcs-world eval");
    let text = String::from_utf8(out.stdout).expect("UTF-8 stdout");
    let v: Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("eval output is not JSON: {e}\n{text}"));

    let obj = v.as_object().expect("one JSON object");
    for key in ["L", "min_q", "min_w", "min_o", "swarms"] {
        assert!(obj.contains_key(key), "eval: no key `{key}` in {text}");
    }
    let swarms = v["swarms"].as_array().expect("swarms: an array");
    assert_eq!(swarms.len(), 2);
    for (s, name) in swarms.iter().zip(["red", "blue"]) {
        assert_eq!(s["name"], name);
        let c = s["centroid"].as_array().expect("centroid");
        assert!(
            c.len() == 2 && c.iter().all(Value::is_f64),
            "centroid {c:?}"
        );
        assert!(s["T"].as_f64().is_some_and(|t| t > 0.0), "T: {}", s["T"]);
        assert!(s["S"].as_f64().is_some_and(|t| t > 0.0), "S: {}", s["S"]);
        for key in ["grad", "velocity"] {
            let rows = s[key]
                .as_array()
                .unwrap_or_else(|| panic!("{key}: an array"));
            assert_eq!(rows.len(), 8, "{key}: one row per individual");
            for r in rows {
                let r = r.as_array().expect("[x, y]");
                assert!(r.len() == 2 && r.iter().all(Value::is_f64), "{key}: {r:?}");
            }
        }
        // The controller of eq. (13) with the paper's μ = φ = 0.001.
        for (g, u) in s["grad"]
            .as_array()
            .unwrap()
            .iter()
            .zip(s["velocity"].as_array().unwrap())
        {
            for axis in 0..2 {
                let (g, u) = (g[axis].as_f64().unwrap(), u[axis].as_f64().unwrap());
                assert!(
                    (u + 0.001 * g).abs() <= 1e-12 * g.abs(),
                    "velocity {u} vs grad {g}"
                );
            }
        }
    }
    assert!(
        v["min_o"].is_null(),
        "no obstacles: min_o must be null, got {}",
        v["min_o"]
    );

    // The same numbers are step 0 of a run of the same scenario, to the last bit.
    let run = short_run(&scratch);
    let (header, rows) = csv(&run.join("lyapunov.csv"));
    let step0 = &rows[0];
    assert_eq!(step0[column(&header, "step")], "0");
    let l_eval = parse_f64(raw_number(&text, "L"));
    let l_csv = parse_f64(&step0[column(&header, "L")]);
    assert_eq!(
        l_eval.to_bits(),
        l_csv.to_bits(),
        "eval L {l_eval:e} vs lyapunov.csv step 0 L {l_csv:e}"
    );
    for key in ["min_q", "min_w"] {
        let (e, c) = (
            parse_f64(raw_number(&text, key)),
            parse_f64(&step0[column(&header, key)]),
        );
        assert_eq!(
            e.to_bits(),
            c.to_bits(),
            "{key}: eval {e:e} vs lyapunov.csv {c:e}"
        );
    }
    assert_eq!(step0[column(&header, "min_o")], "inf");

    // Centroids and T against swarms.csv, velocities against trajectory.csv (step 0).
    let (sh, srows) = csv(&run.join("swarms.csv"));
    for s in swarms {
        let name = s["name"].as_str().unwrap();
        let row = srows
            .iter()
            .find(|r| r[column(&sh, "step")] == "0" && r[column(&sh, "swarm")] == name)
            .unwrap_or_else(|| panic!("no step-0 row for {name} in swarms.csv"));
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-15 * a.abs().max(b.abs());
        assert!(close(
            parse_f64(&row[column(&sh, "cx")]),
            s["centroid"][0].as_f64().unwrap()
        ));
        assert!(close(
            parse_f64(&row[column(&sh, "cy")]),
            s["centroid"][1].as_f64().unwrap()
        ));
        assert!(close(
            parse_f64(&row[column(&sh, "T")]),
            s["T"].as_f64().unwrap()
        ));
    }
    let (th, trows) = csv(&run.join("trajectory.csv"));
    for s in swarms {
        let name = s["name"].as_str().unwrap();
        for (id, u) in s["velocity"].as_array().unwrap().iter().enumerate() {
            let row = trows
                .iter()
                .find(|r| {
                    r[column(&th, "step")] == "0"
                        && r[column(&th, "swarm")] == name
                        && r[column(&th, "id")] == id.to_string()
                })
                .unwrap_or_else(|| panic!("no step-0 row for {name}/{id} in trajectory.csv"));
            for (axis, col) in ["vx", "vy"].into_iter().enumerate() {
                let (a, b) = (parse_f64(&row[column(&th, col)]), u[axis].as_f64().unwrap());
                assert!(
                    (a - b).abs() <= 1e-15 * a.abs().max(b.abs()),
                    "{name}/{id} {col}: {a} vs {b}"
                );
            }
        }
    }
}

/// Two swarms of four packed at Q = W = O = 0.05, targets ~70 away, dopri5 with a first trial
/// step of 1 and loose tolerances: the error control alone accepts a step into a contact at
/// the first step (W ≈ −0.25 when the domain check is removed); the reference must reject it.

#[test]
fn dopri5_reference_from_a_stiff_start_rejects_steps_and_stays_in_the_domain() {
    let scratch = Scratch::new("reference-stiff");
    let file = lbcs_tests::scenario_file("stiff-start.toml");
    let (out, run) = reference(&scratch.join("a"), &[file.to_str().expect("UTF-8 path")]);
    expect_exit(&out, 0, "lbcs-world reference scenarios/stiff-start.toml");
    let summary = json(&run.join("summary.json"));
    assert_eq!(summary["verdict"], "ok", "summary: {summary:#}");
    assert_eq!(summary["violations"], 0);
    let rejected = summary["rejected_steps"].as_u64().expect("rejected_steps");
    assert!(rejected > 0, "a stiff start must reject steps: {summary:#}");
    let (header, rows) = csv(&run.join("lyapunov.csv"));
    assert_eq!(
        rows.len() as u64,
        summary["accepted_steps"].as_u64().unwrap() + 1
    );
    let (q, w, o, l) = (
        column(&header, "min_q"),
        column(&header, "min_w"),
        column(&header, "min_o"),
        column(&header, "L"),
    );
    let mut prev_l = f64::INFINITY;
    for r in &rows {
        for c in [q, w, o] {
            let v = parse_f64(&r[c]);
            assert!(
                v > 0.0,
                "step {}: {} = {v} (outside the domain)",
                r[0],
                header.split(',').nth(c).unwrap()
            );
        }
        let lv = parse_f64(&r[l]);
        assert!(
            lv <= prev_l,
            "step {}: L rose from {prev_l:e} to {lv:e}",
            r[0]
        );
        prev_l = lv;
    }
    let start_gap = parse_f64(&rows[0][q])
        .min(parse_f64(&rows[0][w]))
        .min(parse_f64(&rows[0][o]));
    assert!(
        (0.04..=0.06).contains(&start_gap),
        "stiff start: smallest Q/W/O {start_gap}"
    );
}

#[test]
fn aborted_fixed_step_reference_reports_the_steps_it_took() {
    // Euler with dt = 0.5 from the stiff start: the first step breaks a barrier, the monitor
    // check aborts the run (on_violation = "abort") at step 1.
    let scratch = Scratch::new("reference-abort");
    let text = std::fs::read_to_string(lbcs_tests::scenario_file("stiff-start.toml"))
        .expect("scenarios/stiff-start.toml")
        .replace("integrator = \"dopri5\"", "integrator = \"euler\"")
        .replace("dt = 1.0", "dt = 0.5")
        .replace("t_end = 800.0", "t_end = 10.0");
    let file = scratch.file("stiff-euler.toml", &text);
    let (out, run) = reference(&scratch.join("a"), &[file.to_str().expect("UTF-8 path")]);
    expect_exit(&out, 1, "lbcs-world reference stiff-euler.toml");
    let summary = json(&run.join("summary.json"));
    assert_eq!(summary["verdict"], "failed", "summary: {summary:#}");
    assert!(
        summary["violations"].as_u64().is_some_and(|v| v >= 1),
        "{summary:#}"
    );
    let (_, rows) = csv(&run.join("lyapunov.csv"));
    let logged = rows.len() as u64 - 1;
    assert!(
        logged < 20,
        "the run must stop early, logged {logged} steps"
    );
    assert_eq!(summary["steps"], logged, "{summary:#}");
    assert_eq!(
        summary["accepted_steps"], logged,
        "accepted_steps of an aborted run: {summary:#}"
    );
}

/// The summary's closest approaches and arrival times, recomputed from the logs: distances
/// straight from `trajectory.csv` (every step), arrivals from `swarms.csv`. The radii differ
/// between swarms, so a minimum of W alone would pick the wrong pair.
#[test]
fn summary_reports_clearances_as_lengths_and_arrival_times() {
    let scratch = Scratch::new("clearance");
    let base = std::fs::read_to_string(lbcs_tests::scenario_file("three-swarms-obstacle.toml"))
        .expect("example scenario");
    let mut text = base
        .replacen(
            "radius = 0.5\ntarget = { center = [8.0",
            "radius = 0.8\ntarget = { center = [8.0",
            1,
        )
        .replacen(
            "radius = 0.5\ntarget = { center = [30.0",
            "radius = 0.3\ntarget = { center = [30.0",
            1,
        );
    assert!(text.contains("radius = 0.8") && text.contains("radius = 0.3"));
    text.push_str("\n[monitor]\ntrajectory_every = 1\n");
    let file = scratch.file("radii.toml", &text);
    let (out, run) = reference(&scratch.join("r"), &[file.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(matches!(out.status.code(), Some(0 | 1)), "{stdout}");
    let summary = json(&run.join("summary.json"));
    let radii = [0.5, 0.8, 0.3];
    let names = ["red", "blue", "green"];
    let (obstacle, obstacle_r) = ((30.0, 30.0), 4.0);

    // step → every individual (swarm, x, y)
    let (header, rows) = csv(&run.join("trajectory.csv"));
    let (cs, cw, cx, cy) = (
        column(&header, "step"),
        column(&header, "swarm"),
        column(&header, "x"),
        column(&header, "y"),
    );
    let mut steps: std::collections::BTreeMap<u64, Vec<(usize, f64, f64)>> = Default::default();
    for r in &rows {
        let k = names.iter().position(|n| *n == r[cw]).expect("known swarm");
        steps.entry(r[cs].parse().unwrap()).or_default().push((
            k,
            parse_f64(&r[cx]),
            parse_f64(&r[cy]),
        ));
    }
    let mut best = [(f64::INFINITY, 0u64); 3]; // within, between, obstacle
    for (&step, inds) in &steps {
        for (a, &(ka, xa, ya)) in inds.iter().enumerate() {
            let to_obstacle = (xa - obstacle.0).hypot(ya - obstacle.1) - radii[ka] - obstacle_r;
            if to_obstacle < best[2].0 {
                best[2] = (to_obstacle, step);
            }
            for &(kb, xb, yb) in &inds[a + 1..] {
                let gap = (xa - xb).hypot(ya - yb) - radii[ka] - radii[kb];
                let set = usize::from(ka != kb);
                if gap < best[set].0 {
                    best[set] = (gap, step);
                }
            }
        }
    }
    for (key, (gap, step)) in ["within_swarm", "between_swarms", "obstacle"]
        .iter()
        .zip(best)
    {
        let c = &summary["clearance"][key];
        let got = c["gap"]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}: {summary:#}"));
        assert!(
            (got - gap).abs() <= 1e-9,
            "{key}: summary {got}, from the trajectory {gap}"
        );
        assert_eq!(c["step"].as_u64(), Some(step), "{key}");
        assert!(
            stdout.contains(&format!("{got:.4} at t = ")),
            "{key} in the human summary:\n{stdout}"
        );
    }

    let (header, rows) = csv(&run.join("swarms.csv"));
    let (ct, cw, cd) = (
        column(&header, "t"),
        column(&header, "swarm"),
        column(&header, "target_distance"),
    );
    for name in names {
        let first = rows
            .iter()
            .find(|r| r[cw] == name && parse_f64(&r[cd]) <= 1.0)
            .map(|r| parse_f64(&r[ct]));
        // serde_json's default float parsing is not exact; 1e-9 is far below one step.
        let near = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-9,
            (a, b) => a == b,
        };
        assert!(
            near(summary["arrival_t"][name].as_f64(), first),
            "{name}: {first:?}"
        );
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("swarm {name}:")))
            .unwrap_or_else(|| panic!("swarm {name} in:\n{stdout}"));
        match first {
            Some(t) => {
                let shown = line
                    .split("entered its target disk at t = ")
                    .nth(1)
                    .and_then(|rest| rest.split(';').next())
                    .map(parse_f64);
                assert!(near(shown, Some(t)), "{line}");
            }
            None => assert!(line.contains("never entered"), "{line}"),
        }
    }
    assert!(
        names.iter().any(|n| summary["arrival_t"][n].is_f64()),
        "some swarm arrives by t = 600: {summary:#}"
    );
}
