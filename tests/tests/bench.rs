//! Smoke test of `lbcs-world bench --quick`: the files appear and every number is present,
//! finite, positive and consistent with the others. Never a timing: benchmarks measure,
//! tests check behaviour (DESIGN §9).

use lbcs_tests::{isolated, world};
use serde_json::Value;

fn number(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(
        x.is_finite() && x > 0.0,
        "{what} = {x} is not finite and positive"
    );
    x
}

fn latency(v: &Value, what: &str) {
    let get = |k: &str| number(&v[k], &format!("{what}.{k}"));
    let (min, med, p99, p999, max) = (
        get("min_us"),
        get("median_us"),
        get("p99_us"),
        get("p99_9_us"),
        get("max_us"),
    );
    assert!(
        min <= med && med <= p99 && p99 <= p999 && p999 <= max,
        "{what}: percentiles out of order: {v}"
    );
    let mean = get("mean_us");
    assert!(min <= mean && mean <= max, "{what}: mean out of range: {v}");
    assert!(get("samples") >= 10.0, "{what}: too few samples: {v}");
}

/// How a transport's rounds split between those that slept and those that did not (`splits`
/// of an exchange): shares in [0, 1], a median for each kind there was, and the median of two
/// successive laps within the laps' range.
fn split(exchange: &Value, transport: &str, what: &str) {
    let v = &exchange["splits"][transport];
    let l = &exchange[transport];
    let what = format!("{what}.splits.{transport}");
    assert_eq!(v["rounds"], l["samples"], "{what}: every lap is split: {v}");
    let share = |k: &str| {
        let x = v[k].as_f64().unwrap_or(f64::NAN);
        assert!((0.0..=1.0).contains(&x), "{what}.{k} = {x}");
        x
    };
    let slept = share("slept_share");
    share("alternation");
    for (kind, present) in [
        ("slept_median_us", slept > 0.0),
        ("awake_median_us", slept < 1.0),
    ] {
        if present {
            number(&v[kind], &format!("{what}.{kind}"));
        } else {
            assert!(v[kind].is_null(), "{what}.{kind}: none of that kind: {v}");
        }
    }
    let pairs = number(&v["pair_median_us"], &format!("{what}.pair_median_us"));
    let (min, max) = (
        number(&l["min_us"], "min_us"),
        number(&l["max_us"], "max_us"),
    );
    assert!(
        min <= pairs && pairs <= max,
        "{what}: {pairs} outside [{min}, {max}]"
    );
}

/// The larger of the two numbers (steps per second of two runs) under `key`.
fn faster_of_two(m: &Value, key: &str) -> f64 {
    let both: Vec<f64> = m[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} is missing: {m}"))
        .iter()
        .map(|r| number(r, key))
        .collect();
    assert_eq!(both.len(), 2, "{key}: {m}");
    both[0].max(both[1])
}

#[test]
fn quick_bench_writes_sane_results() {
    isolated("bench", |iso| {
        let out = iso.scratch.join("bench");
        let status = world(&[
            "bench",
            "--quick",
            "--trace",
            "-q",
            "--out",
            out.to_str().expect("utf-8 path"),
            "--run-id",
            &iso.run_id,
        ])
        .stdout(std::process::Stdio::null())
        .status()
        .expect("run lbcs-world bench");
        assert!(status.success(), "lbcs-world bench --quick: {status}");
        for f in ["bench.json", "bench.md", "latency.png"] {
            let len = std::fs::metadata(out.join(f)).map_or(0, |m| m.len());
            assert!(len > 0, "{f} is missing or empty");
        }
        // `--trace`: each lockstep row's timeline, a `round` span per round of each agent.
        for row in ["lockstep-k2", "lockstep-k4-pinned-events"] {
            let trace: Value =
                serde_json::from_str(&lbcs_tests::read(&out, &format!("trace-{row}.json")))
                    .expect("the trace is JSON");
            let rounds = trace["traceEvents"]
                .as_array()
                .expect("traceEvents")
                .iter()
                .filter(|e| e["ph"] == "X" && e["name"] == "round")
                .count();
            assert!(rounds > 100, "trace-{row}.json has {rounds} round spans");
        }
        let png = std::fs::read(out.join("latency.png")).expect("read latency.png");
        assert!(png.starts_with(b"\x89PNG"), "latency.png is no PNG");
        let j: Value = serde_json::from_str(&lbcs_tests::read(&out, "bench.json"))
            .expect("bench.json is JSON");

        // Every domain the bench used is checked for leftovers by the harness, too.
        let domains = j["domains"].as_array().expect("domains");
        assert!(!domains.is_empty());
        for d in domains {
            iso.sub_run(d.as_str().expect("domain name"));
        }
        assert_eq!(j["leftovers"], serde_json::json!([]), "leftovers");

        let m = &j["machine"];
        assert!(!m["cpu"].as_str().unwrap_or("").is_empty(), "cpu model");
        assert!(!m["kernel"].as_str().unwrap_or("").is_empty(), "kernel");
        number(&m["cores"], "cores");

        latency(&j["floor"]["event"], "floor.event");
        latency(&j["floor"]["busy"], "floor.busy");
        latency(&j["floor"]["event_pinned"], "floor.event_pinned");
        latency(&j["floor"]["event_unpinned"], "floor.event_unpinned");
        // The floor is the faster event-driven placement.
        let med = |k: &str| j["floor"][k]["median_us"].as_f64().unwrap_or(f64::NAN);
        assert_eq!(
            med("event"),
            med("event_pinned").min(med("event_unpinned")),
            "floor"
        );
        let lockstep = j["lockstep"].as_array().expect("lockstep");
        let ks: Vec<u64> = lockstep
            .iter()
            .map(|l| l["swarms"].as_u64().unwrap_or(0))
            .collect();
        assert_eq!(ks, [2, 2, 2, 4, 4, 4]);
        let flag = |name: &str| -> Vec<bool> {
            lockstep
                .iter()
                .map(|l| l[name].as_bool().expect(name))
                .collect()
        };
        assert_eq!(flag("pinned"), [false, true, true, false, true, true]);
        assert_eq!(flag("doorbells"), [true, true, false, true, true, false]);
        for l in lockstep {
            latency(&l["latency"], "lockstep");
            number(&l["rounds"], "lockstep.rounds");
        }

        let exchange = j["bare_exchange"].as_array().expect("bare_exchange");
        let ks: Vec<u64> = exchange
            .iter()
            .map(|e| e["swarms"].as_u64().unwrap_or(0))
            .collect();
        assert_eq!(ks, [2, 4]);
        for e in exchange {
            latency(&e["lbcs"], "bare_exchange.lbcs");
            latency(&e["uds"], "bare_exchange.uds");
            latency(&e["futex"], "bare_exchange.futex");
            number(&e["rounds"], "bare_exchange.rounds");
            for t in ["lbcs", "uds", "futex"] {
                split(e, t, "bare_exchange");
            }
        }

        let payload = j["payload"].as_array().expect("payload");
        let sizes: Vec<u64> = payload
            .iter()
            .map(|p| p["individuals_per_swarm"].as_u64().unwrap_or(0))
            .collect();
        assert_eq!(sizes.first(), Some(&8));
        assert_eq!(sizes.last(), Some(&65_536));
        assert!(sizes.windows(2).all(|w| w[0] < w[1]), "{sizes:?}");
        // The smallest payload again with both peers on one CPU.
        let one_cpu = j["payload_one_cpu"].as_array().expect("payload_one_cpu");
        let one_cpu_sizes: Vec<u64> = one_cpu
            .iter()
            .map(|p| p["individuals_per_swarm"].as_u64().unwrap_or(0))
            .collect();
        assert_eq!(one_cpu_sizes, [8]);
        for p in payload.iter().chain(one_cpu) {
            latency(&p["lbcs"], "payload.lbcs");
            latency(&p["uds"], "payload.uds");
            latency(&p["futex"], "payload.futex");
            for t in ["lbcs", "uds", "futex"] {
                split(p, t, "payload");
            }
            // Baseline over lbcs, by medians and by means.
            for (key, stat) in [("speedup", "median_us"), ("speedup_mean", "mean_us")] {
                let ratio = p["uds"][stat].as_f64().unwrap_or(0.0)
                    / p["lbcs"][stat].as_f64().unwrap_or(1.0);
                let speedup = number(&p[key], key);
                assert!(
                    (speedup - ratio).abs() <= 1e-9 * ratio,
                    "{key} {speedup} vs {ratio}"
                );
            }
        }

        let model = j["model"].as_array().expect("model");
        let ns: Vec<u64> = model
            .iter()
            .map(|m| m["individuals"].as_u64().unwrap_or(0))
            .collect();
        // --quick leaves out N = 8,192 (the full bench has it).
        assert_eq!(ns, [16, 256, 2_048, 4_096]);
        for m in model {
            let run = number(&m["run_steps_per_s"], "run_steps_per_s");
            let reference = number(&m["reference_steps_per_s"], "reference_steps_per_s");
            // The faster of the two reference runs, one before and one after the runs.
            assert_eq!(reference, faster_of_two(m, "reference_runs_steps_per_s"));
            let ratio = number(&m["ratio"], "ratio");
            assert!((ratio - run / reference).abs() <= 1e-9 * ratio);
            let pinned = number(&m["run_pinned_steps_per_s"], "run_pinned_steps_per_s");
            assert_eq!(pinned, faster_of_two(m, "run_pinned_runs_steps_per_s"));
            let ratio_pinned = number(&m["ratio_pinned"], "ratio_pinned");
            assert!((ratio_pinned - pinned / reference).abs() <= 1e-9 * ratio_pinned);
            // Each agent's mean round is its work plus its waits, and the slower agent's round
            // against the reference's share of a round (an rk4 stage, one of two swarms) is
            // the pinned ratio.
            // From 2,048 on, the two-process ceiling, and the run's ratio against it.
            let n = m["individuals"].as_u64().unwrap();
            if n >= 2_048 {
                let ceiling = number(&m["two_process_ceiling"], "two-process ceiling");
                let of = number(&m["ratio_of_ceiling"], "ratio of the ceiling");
                assert!((of - ratio / ceiling).abs() <= 1e-9 * of, "{m}");
                // Flagged exactly when it is more than two processes get from the CPUs, or
                // less than `run` reached against `reference`.
                let flagged = m["ceiling_implausible"].as_bool().expect("ceiling flag");
                let cpus = std::thread::available_parallelism().map_or(1, usize::from);
                let beyond = ceiling > cpus.min(2) as f64 || ceiling < ratio;
                assert_eq!(flagged, beyond, "{m}");
            } else {
                assert!(m["two_process_ceiling"].is_null(), "{m}");
            }
            let share = number(&m["reference_round_ms_per_swarm"], "reference share");
            assert!((share - 1e3 / reference / 4.0 / 2.0).abs() <= 1e-9 * share);
            let agents = m["run_pinned_agents"]
                .as_array()
                .expect("run_pinned_agents");
            assert_eq!(agents.len(), 2, "{m}");
            let mut slower_round_ms = 0.0f64;
            for a in agents {
                assert!(a["rounds"].as_u64().unwrap_or(0) > 0, "{a}");
                let round = number(&a["round_ms"], "round_ms");
                let work = number(&a["work_ms"], "work_ms");
                let wait = a["wait_ms"].as_f64().expect("wait_ms");
                assert!(wait >= 0.0 && work <= round, "{a}");
                assert!((work + wait - round).abs() <= 1e-9 * round, "{a}");
                slower_round_ms = slower_round_ms.max(round);
            }
            let decomposed = 2.0 * share / slower_round_ms;
            assert!(
                (decomposed - ratio_pinned).abs() <= 1e-9 * ratio_pinned,
                "{decomposed} vs {ratio_pinned}"
            );
            number(&m["run_wall_s"], "run_wall_s");
            // `auto` packs the two agents of N = 16 (8 × 16 pairs a round) and leaves the
            // larger runs (128 × 256 pairs and more) to the scheduler.
            let placement = if m["individuals"] == 16 {
                "pack"
            } else {
                "scheduler"
            };
            assert_eq!(m["run_placement"], placement, "{m}");
            number(&m["run_cores"], "run_cores");
            number(&m["reference_cores"], "reference_cores");
            number(&m["reference_wall_s"], "reference_wall_s");
            // The distributed run and the reference end in the same state, bit for bit.
            assert_eq!(m["identical"], Value::Bool(true), "{m}");
        }

        let paper = &j["paper_end_to_end"];
        let median = number(&paper["median_s"], "paper median");
        let runs = paper["runs_s"].as_array().expect("runs_s");
        assert!(!runs.is_empty());
        let runs: Vec<f64> = runs.iter().map(|r| number(r, "paper run")).collect();
        assert!(runs.contains(&median));
        // The same runs with the scheduler's placement, for comparison.
        let scheduler: Vec<f64> = paper["scheduler_runs_s"]
            .as_array()
            .expect("scheduler_runs_s")
            .iter()
            .map(|r| number(r, "paper run, scheduler's placement"))
            .collect();
        assert_eq!(scheduler.len(), runs.len());
        assert!(scheduler.contains(&number(&paper["scheduler_median_s"], "scheduler median")));
        // And with `--trace`, for what the timeline costs.
        let traced = paper["traced_runs_s"].as_array().expect("traced_runs_s");
        assert_eq!(traced.len(), runs.len());
        number(&paper["traced_median_s"], "traced median");
        // And with a monitor that believes the agents, for what its checks cost.
        let trusting = paper["trusting_runs_s"]
            .as_array()
            .expect("trusting_runs_s");
        assert_eq!(trusting.len(), runs.len());
        number(&paper["trusting_median_s"], "trusting median");

        // The monitor's price: both monitors at each N, their CPU a share of the run's.
        let monitor = j["monitor_checks"].as_array().expect("monitor_checks");
        let sizes: Vec<u64> = monitor
            .iter()
            .map(|m| m["individuals"].as_u64().unwrap())
            .collect();
        assert_eq!(sizes, [16, 256]);
        for m in monitor {
            assert!(m["verify_every"].as_u64().unwrap() >= 1, "{m}");
            for side in ["checked", "trusting"] {
                let cpu = number(&m[side]["monitor_cpu_s"], "monitor CPU");
                let share = number(&m[side]["share"], "monitor share");
                assert!(cpu > 0.0 && share > 0.0 && share <= 1.0, "{side}: {m}");
            }
        }

        let targets = j["targets"].as_array().expect("targets");
        assert_eq!(targets.len(), 9, "{targets:?}");
        for t in targets {
            number(&t["value"], "target value");
            number(&t["limit"], "target limit");
            assert!(t["met"].is_boolean());
            // A target without a result is never met.
            let measured = t["measured"].as_bool().expect("measured");
            assert!(measured || t["met"] == false, "{t}");
        }
        let md = lbcs_tests::read(&out, "bench.md");
        assert!(md.contains("each agent's rounds, work and waits"), "{md}");
        assert!(md.contains("\nModel N = 2 × 2,048 (`run --pin`): "), "{md}");
        assert!(
            md.contains("| floor: iceoryx2 one-way, event-driven, unpinned |"),
            "{md}"
        );
        assert!(!md.contains("NaN"), "{md}");
        assert!(md.contains("| bare exchange, K = 4, "), "{md}");
        assert!(md.contains("Bounds from below"), "{md}");
        assert!(
            md.contains("### How the rounds split")
                && md.contains("| payload, K = 2, 8/swarm | futex |")
                && md.contains("Payload 8/swarm by medians: lbcs's median"),
            "{md}"
        );
        assert!(
            md.contains("Doorbells against iceoryx2's events")
                && md.contains("`run --pin --no-doorbells`"),
            "{md}"
        );
        assert!(
            md.contains("| payload, K = 2, 8 individuals/swarm |")
                && md.contains("against the cheapest event-driven exchange"),
            "{md}"
        );
        assert!(
            md.contains("### Both peers on one CPU")
                && md.contains(
                    "\nPayload 8/swarm with both peers on one CPU (no CPU woken): baseline / lbcs "
                ),
            "{md}"
        );

        // Built with the tunnel, the bench also measures across two domains.
        let across = &j["across_hosts"];
        if cfg!(feature = "tunnel") {
            latency(&across["floor"], "across_hosts.floor");
            latency(&across["round"]["latency"], "across_hosts.round");
            assert_eq!(across["round"]["swarms"], 2, "{across}");
            number(&across["round"]["rounds"], "across_hosts.round.rounds");
            assert!(
                md.contains("| floor: one-way through the tunnel, event-driven |"),
                "{md}"
            );
        } else {
            assert!(across.is_null(), "{across}");
            assert!(md.contains("without the `tunnel` feature"), "{md}");
        }
    });
}

#[test]
fn bad_bench_input_names_the_flag() {
    isolated("bench-bad", |iso| {
        let out = lbcs_tests::output(world(&[
            "bench",
            "--quick",
            "--run-id",
            "no spaces allowed",
            "--out",
            iso.scratch.join("b").to_str().expect("utf-8 path"),
        ]));
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--run-id"), "{err}");
        assert_eq!(
            err.trim()
                .lines()
                .filter(|l| l.starts_with("error"))
                .count(),
            1,
            "{err}"
        );
    });
}
