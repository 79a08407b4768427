//! The example scenarios in `scenarios/` are valid and run clean, and `paper.toml` is the embedded
//! default.

use lbcs_tests::{Scratch, output, scenario_file, world};

#[test]
fn paper_file_is_the_embedded_default() {
    let printed = output(world(&["scenario"]));
    assert!(printed.status.success());
    let file = std::fs::read(scenario_file("paper.toml")).expect("scenarios/paper.toml");
    assert_eq!(
        printed.stdout, file,
        "scenarios/paper.toml must equal `lbcs-world scenario`"
    );
}

#[test]
fn every_example_scenario_checks_and_runs_clean() {
    let scratch = Scratch::new("examples");
    let dir = scenario_file("");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).expect("scenarios/") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let o = output(world(&["check", path.to_str().expect("utf8 path")]));
            assert!(
                o.status.success(),
                "{}: {}",
                path.display(),
                String::from_utf8_lossy(&o.stderr)
            );
            // And it runs clean: no violation, every swarm arrives.
            let out = scratch.join(&format!("run-{seen}"));
            let o = output(world(&[
                "reference",
                path.to_str().expect("utf8 path"),
                "--out",
                out.to_str().expect("utf8 path"),
                "--json",
            ]));
            let summary: serde_json::Value =
                serde_json::from_slice(&o.stdout).expect("--json prints the summary");
            assert_eq!(
                (o.status.code(), &summary["verdict"]),
                (Some(0), &serde_json::json!("ok")),
                "{}: {summary:#}",
                path.display()
            );
            seen += 1;
        }
    }
    assert!(
        seen >= 4,
        "expected the paper, three-swarm, four-swarm and stiff-start scenarios, found {seen}"
    );
}

/// The plots exist after `reference` and `lbcs-monitor plot` redraws them from the files alone.
#[test]
fn runs_leave_plots_that_can_be_redrawn() {
    let scratch = lbcs_tests::Scratch::new("plots");
    let out = scratch.join("run");
    let o = output(world(&[
        "reference",
        "--t-end",
        "120",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(o.status.code(), Some(1), "t = 120 is too early to arrive");
    let pngs = ["lyapunov.png", "velocities.png", "positions.png"];
    for p in pngs {
        let bytes = std::fs::read(out.join(p)).unwrap_or_else(|e| panic!("{p}: {e}"));
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{p} is a PNG");
        assert!(
            bytes.len() > 20_000,
            "{p} has content ({} bytes)",
            bytes.len()
        );
        std::fs::remove_file(out.join(p)).unwrap();
    }
    let mut plot = std::process::Command::new(lbcs_tests::bin("lbcs-monitor"));
    plot.arg("plot").arg(&out);
    let o = output(plot);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for p in pngs {
        assert!(out.join(p).exists(), "{p} redrawn");
    }
}
