//! The runs in progress on this machine, so that `lbcs-monitor watch` can list them and
//! attach by run id. The world writes one small JSON file per run into a directory only its
//! user can read, and removes it when the run ends. A file whose world is gone (killed with
//! SIGKILL, say) is stale: listing hides it but leaves it in place, because it is what names
//! the dead run's iceoryx2 domain to the cleaner (`transport::cleanup`), which removes the
//! entry together with what the run left in shared memory.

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
    /// When the world's process started, in clock ticks after boot (field 22 of
    /// `/proc/<pid>/stat`): tells the world from a later process that got its pid. Absent in
    /// entries of older lbcs versions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_start_ticks: Option<u64>,
    /// The iceoryx2 prefix of the world's domain (it names the host's domain in a run spread
    /// over hosts). Absent in entries of older lbcs versions, whose worlds all used the run
    /// id's plain prefix.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iceoryx2_prefix: Option<String>,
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

/// When process `pid` started, in clock ticks after boot (field 22 of `/proc/<pid>/stat`);
/// None if it does not exist or cannot be read here.
pub fn process_start_ticks(pid: u32) -> Option<u64> {
    proc_stat(pid).map(|s| s.start_ticks)
}

/// What `/proc/<pid>/stat` says of a process that this check needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ProcStat {
    /// Field 3: `Z` (zombie) or `X` (dead) for a process that has exited.
    state: char,
    /// Field 22.
    start_ticks: u64,
}

fn proc_stat(pid: u32) -> Option<ProcStat> {
    parse_stat(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

fn parse_stat(stat: &str) -> Option<ProcStat> {
    // Field 2, the command name, is in parentheses and may hold spaces and parentheses itself:
    // count from the last `)`, after which field 3 comes.
    let mut fields = stat[stat.rfind(')')? + 1..].split_whitespace();
    let state = fields.next()?.chars().next()?;
    let start_ticks = fields.nth(22 - 4)?.parse().ok()?;
    Some(ProcStat { state, start_ticks })
}

/// Whether the world of `entry` still runs: its pid is alive (a zombie is not: it has
/// exited, its parent has only not reaped it yet) and, where the entry recorded it, still the
/// same process (a pid is reused once its process has gone). A pid that is alive but whose
/// `/proc` entry cannot be read (one that hides other users' processes) counts as alive, and
/// so does any live pid of an entry of an older lbcs, which recorded no start: a run that
/// might be alive is never taken for dead.
pub fn world_alive(entry: &RunEntry) -> bool {
    if !process_alive(entry.world_pid) {
        return false;
    }
    match proc_stat(entry.world_pid) {
        Some(s) if matches!(s.state, 'Z' | 'X') => false,
        Some(s) => entry.world_start_ticks.is_none_or(|t| t == s.start_ticks),
        None => true,
    }
}

/// One file of the registry: its path and the entry it holds (None when it is not an entry
/// this lbcs can read).
#[derive(Debug, Clone, PartialEq)]
pub struct Listed {
    pub path: PathBuf,
    pub entry: Option<RunEntry>,
}

/// Every file of the registry, alive or stale, in no particular order.
pub fn entries() -> Vec<Listed> {
    let Ok(rd) = std::fs::read_dir(registry_dir()) else {
        return Vec::new();
    };
    rd.flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|path| Listed {
            entry: read_entry(&path),
            path,
        })
        .collect()
}

fn read_entry(path: &Path) -> Option<RunEntry> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

/// Removes a stale entry, unless its file meanwhile holds something else (a new world of the
/// same run id registered itself after `listed` was read); returns whether it removed it.
pub fn unregister(listed: &Listed) -> bool {
    if read_entry(&listed.path) != listed.entry {
        return false;
    }
    std::fs::remove_file(&listed.path).is_ok()
}

/// The runs in progress, oldest first. Stale entries are left for the cleaner.
pub fn list() -> Vec<RunEntry> {
    let mut runs: Vec<RunEntry> = entries()
        .into_iter()
        .filter_map(|l| l.entry)
        .filter(world_alive)
        .collect();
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

    fn entry(run_id: &str, world_pid: u32, world_start_ticks: Option<u64>) -> RunEntry {
        RunEntry {
            run_id: run_id.into(),
            world_pid,
            scenario: "paper".into(),
            swarms: 2,
            individuals: 16,
            started: "2026-12-14T00:00:00Z".into(),
            out: "runs/x".into(),
            world_start_ticks,
            iceoryx2_prefix: None,
        }
    }

    #[test]
    fn entries_appear_while_registered_and_stale_ones_stay_for_the_cleaner() {
        let dir = std::env::temp_dir().join(format!("lbcs-runs-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // SAFETY: this is the only test of the crate that touches the environment.
        unsafe { std::env::set_var(DIR_ENV, &dir) };
        let me = std::process::id();
        let live = entry("r1", me, process_start_ticks(me));
        let reg = register(&live).expect("register");
        assert_eq!(list(), vec![live.clone()]);
        assert_eq!(find("r1"), Some(live.clone()));
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&dir).expect("dir").permissions().mode();
            assert_eq!(mode & 0o777, 0o700);
        }
        drop(reg);
        assert!(list().is_empty());
        // A world that died without unregistering: pid 0x7fff_fff0 is far above pid_max.
        let stale = entry("r2", 0x7fff_fff0, Some(1));
        std::mem::forget(register(&stale).expect("register"));
        assert!(list().is_empty(), "a stale entry is not listed");
        let listed = entries();
        assert_eq!(listed.len(), 1);
        assert_eq!(
            listed[0].entry.as_ref(),
            Some(&stale),
            "but stays for the cleaner"
        );
        // A new world of the same run id registered meanwhile: its entry is not removed.
        let successor = entry("r2", me, process_start_ticks(me));
        let reg = register(&successor).expect("register");
        assert!(!unregister(&listed[0]));
        assert_eq!(find("r2"), Some(successor));
        drop(reg);
        std::mem::forget(register(&stale).expect("register"));
        assert!(unregister(&entries()[0]));
        assert!(entries().is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_reused_pid_is_not_the_world_and_old_entries_go_by_the_pid() {
        let me = std::process::id();
        let ticks = process_start_ticks(me).expect("this process's start");
        assert_eq!(process_start_ticks(me), Some(ticks), "the same each time");
        assert!(world_alive(&entry("r", me, Some(ticks))));
        assert!(
            !world_alive(&entry("r", me, Some(ticks + 1))),
            "another process with the world's pid"
        );
        assert!(
            world_alive(&entry("r", me, None)),
            "an older entry: the pid alone"
        );
        assert!(!world_alive(&entry("r", 0x7fff_fff0, None)));
        // A world that has exited but is not reaped yet (a zombie) is gone.
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = child.id();
        let ticks = process_start_ticks(pid);
        let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while proc_stat(pid).is_some_and(|s| s.state != 'Z') {
            assert!(std::time::Instant::now() < until, "`true` did not exit");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(process_alive(pid), "a zombie still answers signal 0");
        assert!(!world_alive(&entry("r", pid, ticks)));
        child.wait().expect("reap");
        // An entry written before the start ticks were recorded reads as one without them.
        let old = r#"{"run_id":"r","world_pid":1,"scenario":"paper","swarms":2,"individuals":16,"started":"2026-12-14T00:00:00Z","out":"runs/x"}"#;
        let parsed: RunEntry = serde_json::from_str(old).expect("an older entry");
        assert_eq!(parsed.world_start_ticks, None);
        assert_eq!(parsed.iceoryx2_prefix, None);
    }

    #[test]
    fn the_state_and_start_are_read_past_a_name_with_spaces_and_parentheses() {
        // The kernel's format; a command name may hold anything but a NUL.
        let stat =
            "4242 (a) b (c)) Z 1 4242 4242 0 -1 4194560 100 0 0 0 1 2 0 0 20 0 1 0 987654 12345 67";
        assert_eq!(
            parse_stat(stat),
            Some(ProcStat {
                state: 'Z',
                start_ticks: 987_654
            })
        );
        assert_eq!(parse_stat("4242 (truncated"), None);
        assert_eq!(parse_stat("4242 (short) S 1 2"), None);
        assert_eq!(process_start_ticks(0x7fff_fff0), None);
        assert!(proc_stat(std::process::id()).is_some_and(|s| s.state != 'Z'));
    }
}
