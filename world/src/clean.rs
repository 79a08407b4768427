//! `lbcs-world clean [--dry-run]`, and the same clean-up before every `lbcs-world run` and
//! `link`: what runs whose world is gone left on this machine — their iceoryx2 domains in
//! /dev/shm and iceoryx2's root path, their entries in the run registry — found and removed
//! by `lbcs::transport::cleanup` (its rules say what is never touched).

use lbcs::error::{CommandResult, exit};
use lbcs::transport::cleanup::{self, Mode, Report, file_count, files_and_bytes};

/// `lbcs-world clean`: removes (with `dry_run` only lists) what dead runs left, and says
/// what, with a total; a run that is alive is never touched.
pub fn clean(dry_run: bool) -> CommandResult {
    let mode = if dry_run { Mode::DryRun } else { Mode::Remove };
    lbcs::cli::print_stdout(&report_text(&cleanup::dead_runs(mode), mode));
    Ok(exit::OK)
}

/// Every `lbcs-world run` (and `link`) cleans up after dead runs before it starts its own:
/// each run has a domain of its own, which nothing else would ever open again.
pub fn before_starting() {
    for dead in cleanup::dead_runs(Mode::Remove).removed {
        tracing::info!("cleaned up after {dead}");
    }
}

fn report_text(report: &Report, mode: Mode) -> String {
    let verb = match mode {
        Mode::Remove => "removed",
        Mode::DryRun => "would remove",
    };
    let mut out = String::new();
    for dead in &report.removed {
        let entry = match (&dead.run_id, dead.stuck) {
            (None, _) => String::new(),
            (Some(_), 0) => ", and its registry entry".into(),
            (Some(_), n) => format!(
                "; {} could not be removed, its registry entry stays",
                file_count(n)
            ),
        };
        out.push_str(&format!("{verb} {dead}{entry}\n"));
    }
    for path in &report.unreadable {
        out.push_str(&format!(
            "{verb} {}: not a registry entry this lbcs can read\n",
            path.display()
        ));
    }
    for kept in &report.left_alone {
        out.push_str(&format!(
            "left run {} ({}) alone although its world is gone: {}\n",
            kept.run_id,
            kept.prefix,
            kept.why.reason()
        ));
    }
    if report.removed.is_empty() && report.unreadable.is_empty() {
        out.push_str(&format!(
            "nothing to clean: no dead run left anything behind (run registry: {})\n",
            lbcs::runs::registry_dir().display()
        ));
        return out;
    }
    let total_files: usize = report.removed.iter().map(|d| d.files).sum();
    let total_bytes: u64 = report.removed.iter().map(|d| d.bytes).sum();
    let runs = report.removed.len();
    out.push_str(&format!(
        "total: {verb} {} of {runs} dead run{}{}\n",
        files_and_bytes(total_files, total_bytes),
        if runs == 1 { "" } else { "s" },
        match mode {
            Mode::Remove => "",
            Mode::DryRun => " (dry run: nothing was changed)",
        }
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use lbcs::transport::cleanup::{DeadRun, Kept, LeftAlone};

    fn dead(run_id: Option<&str>, files: usize, bytes: u64, stuck: usize) -> DeadRun {
        DeadRun {
            run_id: run_id.map(str::to_string),
            prefix: "lbcs_0123456789abcdef_".into(),
            files,
            bytes,
            stuck,
        }
    }

    #[test]
    fn the_report_says_what_went_and_the_total() {
        let report = Report {
            removed: vec![
                dead(Some("paper-1"), 122, 1_000_000, 0),
                dead(None, 1, 16, 0),
            ],
            left_alone: vec![LeftAlone {
                run_id: "paper-2".into(),
                prefix: "lbcs_fedcba9876543210_".into(),
                why: Kept::InUse,
            }],
            unreadable: Vec::new(),
        };
        let text = report_text(&report, Mode::Remove);
        assert_eq!(
            text,
            "removed run paper-1 (lbcs_0123456789abcdef_): 122 files, 1000000 bytes, and its registry entry\n\
             removed domain lbcs_0123456789abcdef_ (no registry entry): 1 file, 16 bytes\n\
             left run paper-2 (lbcs_fedcba9876543210_) alone although its world is gone: a process is still in its domain\n\
             total: removed 123 files, 1000016 bytes of 2 dead runs\n"
        );
        let dry = report_text(&report, Mode::DryRun);
        assert!(dry.starts_with("would remove run paper-1"), "{dry}");
        assert!(dry.ends_with("(dry run: nothing was changed)\n"), "{dry}");
        let stuck = Report {
            removed: vec![dead(Some("paper-3"), 3, 30, 2)],
            ..Report::default()
        };
        assert!(
            report_text(&stuck, Mode::Remove).contains(
                "3 files, 30 bytes; 2 files could not be removed, its registry entry stays"
            )
        );
    }

    #[test]
    fn nothing_to_clean_is_said() {
        let text = report_text(&Report::default(), Mode::Remove);
        assert!(text.starts_with("nothing to clean: no dead run left anything behind"));
    }
}
