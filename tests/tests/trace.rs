//! `lbcs-world run --trace`: the run's timeline in `trace.json` (Chrome trace events, as
//! Perfetto reads them) from a real run: valid JSON, a named track per process, one `round`
//! span per round of each agent, spans that nest on every track, the counters.

use std::collections::{BTreeMap, HashMap};

use lbcs_tests::{isolated, output, read, summary, world};
use serde_json::Value;

/// A span's begin and end in integer nanoseconds (the file writes exact decimal µs).
fn span_ns(e: &Value) -> (i64, i64) {
    let ns = |v: &Value| (v.as_f64().expect("a number") * 1000.0).round() as i64;
    let begin = ns(&e["ts"]);
    (begin, begin + ns(&e["dur"]))
}

/// Every two spans of a track are either nested or disjoint.
fn assert_nested(track: &str, mut spans: Vec<(i64, i64, String)>) {
    // Outer spans first where two begin together.
    spans.sort_by_key(|&(b, e, _)| (b, -e));
    let mut open: Vec<(i64, i64, String)> = Vec::new();
    for span in spans {
        while open.last().is_some_and(|top| top.1 <= span.0) {
            open.pop();
        }
        if let Some(top) = open.last() {
            assert!(
                span.1 <= top.1,
                "{track}: `{}` [{}, {}] overlaps `{}` [{}, {}] without nesting",
                span.2,
                span.0,
                span.1,
                top.2,
                top.0,
                top.1
            );
        }
        open.push(span);
    }
}

#[test]
fn a_traced_run_has_a_track_per_process_and_a_round_span_per_round() {
    isolated("trace", |iso| {
        let out = iso.scratch.join("run");
        let o = output(world(&[
            "run",
            "--t-end",
            "2",
            "--trace",
            "--run-id",
            &iso.run_id,
            "--out",
            out.to_str().unwrap(),
        ]));
        assert!(
            matches!(o.status.code(), Some(0 | 1)),
            "run failed ({:?}): {}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            !out.join("trace.parts").exists(),
            "the parts are merged and removed"
        );
        let trace: Value = serde_json::from_str(&read(&out, "trace.json")).expect("valid JSON");
        let events = trace["traceEvents"].as_array().expect("traceEvents");

        let names: HashMap<u64, String> = events
            .iter()
            .filter(|e| e["ph"] == "M" && e["name"] == "process_name")
            .map(|e| {
                let name = e["args"]["name"].as_str().expect("a name");
                (e["pid"].as_u64().expect("a pid"), name.to_string())
            })
            .collect();
        let mut tracks: Vec<&str> = names.values().map(String::as_str).collect();
        tracks.sort_unstable();
        assert_eq!(tracks, ["agent blue", "agent red", "monitor", "world"]);

        let mut spans: BTreeMap<&str, Vec<(i64, i64, String)>> = BTreeMap::new();
        for e in events.iter().filter(|e| e["ph"] == "X") {
            let track = names[&e["pid"].as_u64().unwrap()].as_str();
            assert_eq!(e["pid"], e["tid"], "one thread track per process");
            let (begin, end) = span_ns(e);
            spans.entry(track).or_default().push((
                begin,
                end,
                e["name"].as_str().unwrap().to_string(),
            ));
        }
        let rounds = summary(&out)["rounds"].as_u64().expect("summary rounds");
        assert_eq!(rounds, 160, "40 rk4 steps of 4 rounds");
        for agent in ["agent red", "agent blue"] {
            let spans_of = |name: &str| spans[agent].iter().filter(|s| s.2 == name).count();
            assert_eq!(
                spans_of("round") as u64,
                rounds,
                "{agent}: a span per round"
            );
            assert!(spans_of("wait") > 0 && spans_of("compute") > 0 && spans_of("publish") > 0);
        }
        assert!(spans["monitor"].iter().any(|s| s.2 == "log"));
        for name in ["start-up", "run", "stop"] {
            assert!(spans["world"].iter().any(|s| s.2 == name), "world `{name}`");
        }
        for (track, list) in spans {
            assert_nested(track, list);
        }

        let counters: Vec<&str> = events
            .iter()
            .filter(|e| e["ph"] == "C")
            .map(|e| e["name"].as_str().unwrap())
            .collect();
        assert!(counters.contains(&"L") && counters.contains(&"horizon"));
    });
}
