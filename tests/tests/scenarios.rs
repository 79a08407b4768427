//! The example scenarios in `scenarios/` are valid, and `paper.toml` is the embedded default.

use lbcs_tests::{output, scenario_file, world};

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
fn every_example_scenario_checks() {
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
            seen += 1;
        }
    }
    assert!(
        seen >= 3,
        "expected the paper, three-swarm and four-swarm scenarios, found {seen}"
    );
}
