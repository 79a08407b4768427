//! The runs in progress on this machine, so that `lbcs-monitor watch` can list them and
//! attach by run id. The world writes one small JSON file per run into a directory only its
//! user can read, and removes it when the run ends; a file whose world is gone is stale and
//! is removed by whoever lists the runs.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Failure, io_failure};

/// Overrides where the registry lives (tests give each run its own).
pub const DIR_ENV: &str = "LBCS_RUNTIME_DIR";

/// One run in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEntry {
    pub run_id: String,
    pub world_pid: u32,
    pub scenario: String,
    pub swarms: usize,
    pub individuals: usize,
    /// UTC, ISO 8601.
    pub started: String,
    pub out: PathBuf,
}

/// `$LBCS_RUNTIME_DIR`, else `$XDG_RUNTIME_DIR/lbcs`, else `/tmp/lbcs-<uid>`.
pub fn registry_dir() -> PathBuf {
    if let Some(d) = std::env::var_os(DIR_ENV).filter(|d| !d.is_empty()) {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        return PathBuf::from(d).join("lbcs");
    }
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    std::env::temp_dir().join(format!("lbcs-{uid}"))
}

fn entry_path(dir: &Path, run_id: &str) -> PathBuf {
    dir.join(format!("{run_id}.json"))
}

/// The registration of a run; removes its entry when dropped.
#[derive(Debug)]
pub struct Registration {
    path: PathBuf,
}

impl Drop for Registration {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Records `entry` as in progress.
pub fn register(entry: &RunEntry) -> Result<Registration, Failure> {
    let dir = registry_dir();
    create_private_dir(&dir)?;
    let path = entry_path(&dir, &entry.run_id);
    let text = serde_json::to_string_pretty(entry)
        .map_err(|e| Failure::runtime(format!("cannot describe run {}: {e}", entry.run_id)))?;
    // Write then rename, so a reader never sees half a file.
    let tmp = dir.join(format!(".{}.json.tmp", entry.run_id));
    std::fs::write(&tmp, text).map_err(|e| io_failure("write", &tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| io_failure("write", &path, e))?;
    Ok(Registration { path })
}

fn create_private_dir(dir: &Path) -> Result<(), Failure> {
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(|e| io_failure("create directory", dir, e))?;
    let meta = std::fs::metadata(dir).map_err(|e| io_failure("read", dir, e))?;
    if meta.permissions().mode() & 0o077 != 0 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .map_err(|e| io_failure("restrict permissions of", dir, e))?;
    }
    Ok(())
}

fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: signal 0 only checks that the process exists and may be signalled.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The runs in progress, oldest first; entries of worlds that are gone are removed.
pub fn list() -> Vec<RunEntry> {
    let dir = registry_dir();
    let Ok(rd) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut runs = Vec::new();
    for e in rd.flatten() {
        let path = e.path();
        if path.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let entry = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<RunEntry>(&t).ok());
        match entry {
            Some(run) if process_alive(run.world_pid) => runs.push(run),
            _ => {
                let _ = std::fs::remove_file(&path);
            }
        }
    }
    runs.sort_by(|a, b| a.started.cmp(&b.started).then(a.run_id.cmp(&b.run_id)));
    runs
}

/// The run in progress with this id, if its world is alive.
pub fn find(run_id: &str) -> Option<RunEntry> {
    list().into_iter().find(|r| r.run_id == run_id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_appear_while_registered_and_stale_ones_vanish() {
        let dir = std::env::temp_dir().join(format!("lbcs-runs-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // SAFETY: this is the only test of the crate that touches the environment.
        unsafe { std::env::set_var(DIR_ENV, &dir) };
        let entry = RunEntry {
            run_id: "r1".into(),
            world_pid: std::process::id(),
            scenario: "paper".into(),
            swarms: 2,
            individuals: 16,
            started: "2026-12-14T00:00:00Z".into(),
            out: "runs/x".into(),
        };
        let reg = register(&entry).expect("register");
        assert_eq!(list(), vec![entry.clone()]);
        assert_eq!(find("r1"), Some(entry.clone()));
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&dir).expect("dir").permissions().mode();
            assert_eq!(mode & 0o777, 0o700);
        }
        drop(reg);
        assert!(list().is_empty());
        // A world that died without unregistering: pid 0x7fff_fff0 is far above pid_max.
        let stale = RunEntry {
            run_id: "r2".into(),
            world_pid: 0x7fff_fff0,
            ..entry
        };
        std::mem::forget(register(&stale).expect("register"));
        assert!(list().is_empty());
        assert!(!entry_path(&dir, "r2").exists(), "stale entry removed");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
