//! What a sweep keeps of one run in its run directory: the scenario it was started with,
//! its exit code once it finished (`sweep-exit.json`, written by the sweep after the run's
//! world exited), and the test of whether a directory holds a finished run of a given
//! resolved scenario, which `--resume` skips.

use std::path::Path;

use lbcs::error::{Failure, io_failure};
use lbcs::rundir::files::{
    CLEARANCE_CSV, LYAPUNOV_CSV, SCENARIO_TOML, SUMMARY_JSON, SWARMS_CSV, TRAJECTORY_CSV,
};
use lbcs::rundir::{Summary, Verdict};

/// The scenario a run of the sweep is started with.
pub const INPUT_TOML: &str = "scenario-in.toml";
/// The run's world's stdout and stderr.
pub const WORLD_LOG: &str = "world.log";
/// The exit code of a finished run, written by the sweep.
pub const EXIT_JSON: &str = "sweep-exit.json";

/// The logs that a faulted twin must repeat byte for byte.
pub const COMPARED_LOGS: [&str; 4] = [LYAPUNOV_CSV, SWARMS_CSV, TRAJECTORY_CSV, CLEARANCE_CSV];

/// A finished run: how its world exited and its summary (None when it wrote none).
#[derive(Debug, Clone)]
pub struct Record {
    pub exit_code: i32,
    pub summary: Option<Summary>,
}

impl Record {
    pub fn ok(&self) -> bool {
        self.exit_code == 0 && self.verdict() == Some(Verdict::Ok)
    }

    pub fn verdict(&self) -> Option<Verdict> {
        self.summary.as_ref().map(|s| s.verdict)
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ExitFile {
    exit_code: i32,
    run_id: String,
}

/// A fresh run directory with the scenario to start: whatever an earlier, unfinished attempt
/// left there is removed first, so nothing of it can be taken for this run's.
pub fn prepare(dir: &Path, input: &str) -> Result<(), Failure> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(|e| io_failure("remove", dir, e))?;
    }
    std::fs::create_dir_all(dir).map_err(|e| io_failure("create directory", dir, e))?;
    let path = dir.join(INPUT_TOML);
    std::fs::write(&path, input).map_err(|e| io_failure("write", &path, e))
}

/// Marks the run finished with `exit_code`, and reads back what it left.
pub fn finish(dir: &Path, run_id: &str, exit_code: i32) -> Result<Record, Failure> {
    let path = dir.join(EXIT_JSON);
    let exit = ExitFile {
        exit_code,
        run_id: run_id.to_string(),
    };
    lbcs::rundir::write_json(&path, &exit)?;
    Ok(Record {
        exit_code,
        summary: read_summary(dir),
    })
}

fn read_summary(dir: &Path) -> Option<Summary> {
    let text = std::fs::read_to_string(dir.join(SUMMARY_JSON)).ok()?;
    serde_json::from_str(&text).ok()
}

/// The run in `dir` if it finished — the sweep saw its world exit, it is not an interrupted
/// one — and it ran exactly the resolved scenario `resolved`; else None: run it (again).
pub fn finished(dir: &Path, resolved: &str) -> Option<Record> {
    let exit: ExitFile =
        serde_json::from_str(&std::fs::read_to_string(dir.join(EXIT_JSON)).ok()?).ok()?;
    let summary = read_summary(dir)?;
    let same = std::fs::read_to_string(dir.join(SCENARIO_TOML)).ok()? == resolved;
    (same && summary.verdict != Verdict::Interrupted).then_some(Record {
        exit_code: exit.exit_code,
        summary: Some(summary),
    })
}

/// Whether the logs of `twin` are byte for byte those of `plain`; the first that differs
/// (or is missing) otherwise.
pub fn compare_logs(plain: &Path, twin: &Path) -> Result<(), String> {
    for name in COMPARED_LOGS {
        let read = |d: &Path| std::fs::read(d.join(name)).ok();
        match (read(plain), read(twin)) {
            (Some(a), Some(b)) if a == b => {}
            (Some(_), Some(_)) => return Err(format!("{name} differs")),
            _ => return Err(format!("{name} is missing")),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_marked_run_of_the_same_scenario_with_a_summary_counts_as_finished() {
        let dir = std::env::temp_dir().join(format!("lbcs-sweep-record-{}", std::process::id()));
        prepare(&dir, "seed = 1\n").unwrap();
        assert!(finished(&dir, "resolved").is_none(), "nothing ran yet");
        std::fs::write(dir.join(SCENARIO_TOML), "resolved").unwrap();
        // A summary as a run writes it, of the monitor's own type.
        let r = lbcs::scenario::load(None, &lbcs::scenario::Overrides::default()).unwrap();
        let mut s = Summary::without_logs("run", &r, Verdict::Ok, "", 1.0);
        lbcs::rundir::write_json(&dir.join(SUMMARY_JSON), &s).unwrap();
        assert!(
            finished(&dir, "resolved").is_none(),
            "not marked by the sweep"
        );
        finish(&dir, "id", 0).unwrap();
        assert_eq!(finished(&dir, "resolved").unwrap().exit_code, 0);
        assert!(finished(&dir, "other").is_none(), "another scenario");
        s.verdict = Verdict::Interrupted;
        lbcs::rundir::write_json(&dir.join(SUMMARY_JSON), &s).unwrap();
        assert!(finished(&dir, "resolved").is_none(), "interrupted");
        prepare(&dir, "seed = 2\n").unwrap();
        assert!(!dir.join(EXIT_JSON).exists(), "a fresh directory");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn logs_compare_byte_for_byte() {
        let base = std::env::temp_dir().join(format!("lbcs-sweep-logs-{}", std::process::id()));
        let (a, b) = (base.join("a"), base.join("b"));
        for d in [&a, &b] {
            std::fs::create_dir_all(d).unwrap();
            for n in COMPARED_LOGS {
                std::fs::write(d.join(n), "step,t\n0,0\n").unwrap();
            }
        }
        assert_eq!(compare_logs(&a, &b), Ok(()));
        std::fs::write(b.join(SWARMS_CSV), "step,t\n0,1\n").unwrap();
        assert_eq!(compare_logs(&a, &b), Err("swarms.csv differs".into()));
        std::fs::remove_file(b.join(CLEARANCE_CSV)).unwrap();
        std::fs::write(b.join(SWARMS_CSV), "step,t\n0,0\n").unwrap();
        assert_eq!(compare_logs(&a, &b), Err("clearance.csv is missing".into()));
        let _ = std::fs::remove_dir_all(&base);
    }
}
