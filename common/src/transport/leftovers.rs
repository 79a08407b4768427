//! What a domain leaves on the machine: its files in /dev/shm and under iceoryx2's root path,
//! all named with the domain's prefix (see [`super::prefix_for`]). One scan, for the bench's
//! check that nothing was left behind and for the tests' clean-up.

use std::path::{Path, PathBuf};

/// iceoryx2's root path (its default, which lbcs keeps).
pub const ROOT_PATH: &str = "/tmp/iceoryx2";
/// Where iceoryx2 keeps one directory per node (named by its id, not by the prefix).
const NODES: &str = "/tmp/iceoryx2/nodes";

/// Every file and socket whose name starts with `prefix`, in /dev/shm, in iceoryx2's root
/// path, its `services` directory and every node's directory.
pub fn files_with_prefix(prefix: &str) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = ["/dev/shm", NODES, "/tmp/iceoryx2/services", "/tmp/iceoryx2"]
        .iter()
        .map(PathBuf::from)
        .collect();
    if let Ok(rd) = std::fs::read_dir(NODES) {
        dirs.extend(rd.flatten().map(|e| e.path()).filter(|p| p.is_dir()));
    }
    let mut out = Vec::new();
    for dir in dirs {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            // Files and event sockets alike.
            if e.file_name().to_string_lossy().starts_with(prefix) && !e.path().is_dir() {
                out.push(e.path());
            }
        }
    }
    out
}

/// What a domain whose processes have all ended left behind: [`files_with_prefix`] but
/// iceoryx2's per-version management file, which stays by design.
pub fn leftovers(prefix: &str) -> Vec<PathBuf> {
    files_with_prefix(prefix)
        .into_iter()
        .filter(|p| !p.to_string_lossy().ends_with(".global_mgmt"))
        .collect()
}

/// Removes `files` (as [`files_with_prefix`] found them), and the node directories that this
/// leaves empty.
pub fn remove_files(files: &[PathBuf]) {
    for p in files {
        let _ = std::fs::remove_file(p);
        if let Some(dir) = p.parent().filter(|d| d.parent() == Some(Path::new(NODES))) {
            let _ = std::fs::remove_dir(dir);
        }
    }
}
