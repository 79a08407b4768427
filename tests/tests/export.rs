//! The MCAP export (`[monitor] mcap = true`, `lbcs-monitor export`) of a real run, read back
//! with the Python `mcap` package (`tests/python/check_mcap.py`, the venv of
//! `lbcs_tests::tools`): topics, schema names, one message per CSV row and the CSVs' values
//! bit for bit. The run has an obstacle (so the obstacle clearance is finite) and a killed,
//! restarted agent (so `events.jsonl` has lines to export).

use std::path::Path;
use std::process::Command;

use lbcs_tests::{bin, isolated, output, read, scenario_file, tools, world};

/// Rows of a CSV log, its header left out.
fn rows(dir: &Path, name: &str) -> usize {
    read(dir, name).lines().count() - 1
}

fn check_with_python(dir: &Path, mcap: &Path) -> serde_json::Value {
    let o = output({
        let mut c = Command::new(tools::venv_python());
        c.arg(tools::workspace().join("tests/python/check_mcap.py"))
            .arg(dir)
            .arg(mcap);
        c
    });
    assert!(
        o.status.success(),
        "check_mcap.py found a difference ({:?}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("check_mcap.py prints the topics' counts as JSON")
}

#[test]
fn a_runs_mcap_holds_every_row_of_its_logs_bit_for_bit() {
    isolated("export", |iso| {
        let text = std::fs::read_to_string(scenario_file("three-swarms-obstacle.toml"))
            .expect("read the scenario");
        let scenario = iso.scratch.file(
            "obstacle-mcap.toml",
            &format!(
                "{text}\n[monitor]\nmcap = true\ntrajectory_every = 4\n\n\
                 [[fault]]\nat_step = 15\ntarget = \"agent:blue\"\naction = \"kill\"\n"
            ),
        );
        let out = iso.scratch.join("run");
        let o = output(world(&[
            "run",
            scenario.to_str().unwrap(),
            "--t-end",
            "2",
            "--run-id",
            &iso.run_id,
            "--out",
            out.to_str().unwrap(),
        ]));
        // A shortened run does not arrive: verdict failed (exit 1); the logs are whole.
        assert!(
            matches!(o.status.code(), Some(0 | 1)),
            "run failed ({:?}): {}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
        let mcap = out.join("run.mcap");
        assert!(mcap.exists(), "[monitor] mcap = true wrote no run.mcap");
        assert!(
            !out.join("trace.json").exists(),
            "a run without --trace wrote trace.json"
        );

        let counts = check_with_python(&out, &mcap);
        let steps = rows(&out, "lyapunov.csv") as u64;
        assert!(steps >= 40, "the run logged {steps} steps");
        assert_eq!(counts["/lyapunov"], steps);
        assert_eq!(counts["/clearance"], rows(&out, "clearance.csv") as u64);
        for swarm in ["red", "blue", "green"] {
            assert_eq!(counts[format!("/swarms/{swarm}")], steps, "/swarms/{swarm}");
        }
        assert_eq!(
            counts["/scene"],
            steps.div_ceil(4),
            "a scene every 4th step"
        );
        let events = read(&out, "events.jsonl").lines().count() as u64;
        assert!(
            events >= 2,
            "the killed agent's loss and restart are events"
        );
        assert_eq!(counts["/events"], events);

        // The export of a finished run directory is the same file, byte for byte.
        let again = iso.scratch.join("again.mcap");
        let o = output({
            let mut c = Command::new(bin("lbcs-monitor"));
            c.arg("export").arg(&out).arg("--out").arg(&again);
            c
        });
        assert!(
            o.status.success(),
            "lbcs-monitor export failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("again.mcap"),
            "export says what it wrote"
        );
        assert!(
            std::fs::read(&mcap).unwrap() == std::fs::read(&again).unwrap(),
            "exporting the run directory again gives another file"
        );
    });
}

#[test]
fn exporting_a_directory_that_is_no_run_says_so() {
    let dir = std::env::temp_dir().join(format!("lbcs-test-export-empty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let o = output({
        let mut c = Command::new(bin("lbcs-monitor"));
        c.arg("export").arg(&dir);
        c
    });
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(o.status.code(), Some(2), "bad input exits 2");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("scenario.toml") && err.lines().count() <= 3,
        "one clear message naming the missing file: {err}"
    );
}
