//! What a domain leaves on the machine: its files in /dev/shm and under iceoryx2's root path,
//! all named with the domain's prefix (see [`super::prefix_for`]). One scan, for the bench's
//! check that nothing was left behind, the tests' clean-up and the cleaner of dead runs
//! ([`super::cleanup`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The one spelling of [`ROOT_PATH`], for the constants built from it.
macro_rules! root_path {
    () => {
        "/dev/shm/lbcs-iceoryx2"
    };
}

/// iceoryx2's root path in every lbcs domain: a directory in /dev/shm, not iceoryx2's default
/// `/tmp/iceoryx2`. Every node, service and port of a run is a file there (about 30 for each
/// swarm), and where `/tmp` is on a disk each is an inode the file system allocates and frees:
/// on this project's ext4 `/tmp` a run of one step took 1.2–2.6 s at K = 64, 0.7–0.8 s on a
/// tmpfs (`BENCHMARKS.md`). /dev/shm is a tmpfs on every Linux system (POSIX shared memory
/// lives there, iceoryx2's own segments included), so no user has to mount one.
pub const ROOT_PATH: &str = root_path!();
/// [`ROOT_PATH`] as iceoryx2's configuration takes it (`global.root-path`): iceoryx2 joins
/// file names to it as given, so it ends with the separator.
pub const ICEORYX2_ROOT_PATH: &str = concat!(root_path!(), "/");
/// Where iceoryx2 keeps one directory per node (named by its id, not by the prefix), and
/// next to them each node's monitor files (`<prefix><id>.node_monitor` and the like).
pub const NODES: &str = concat!(root_path!(), "/nodes");
/// Where iceoryx2 keeps each service's static configuration and tags.
pub const SERVICES: &str = concat!(root_path!(), "/services");

/// Every file and socket whose name starts with `prefix`, in /dev/shm, in iceoryx2's root
/// path, its `services` directory and every node's directory. The plain prefix of a run
/// starts the prefixes of the run's named domains too (see [`super::prefix_for`]): their
/// files are included.
pub fn files_with_prefix(prefix: &str) -> Vec<PathBuf> {
    scan(|name| name.starts_with(prefix))
}

/// Every file of exactly the domain `prefix`: those of [`files_with_prefix`] but the files of
/// other domains whose prefixes extend it.
pub fn domain_files(prefix: &str) -> Vec<PathBuf> {
    scan(|name| domain_prefix_of(name) == Some(prefix))
}

/// Every lbcs domain with files on this machine, by prefix, with its files (as
/// [`domain_files`] finds them), in one scan.
pub fn domains_on_machine() -> BTreeMap<String, Vec<PathBuf>> {
    let mut domains: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for path in scan(|name| domain_prefix_of(name).is_some()) {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        if let Some(prefix) = name.as_deref().and_then(domain_prefix_of) {
            domains.entry(prefix.to_string()).or_default().push(path);
        }
    }
    domains
}

/// The prefix of the lbcs domain whose file `name` is: `lbcs_<16 hex digits>_`, followed by
/// `<domain>_` for a domain of a run spread over hosts (1 to 16 of a-z 0-9, see
/// `cli::validate_domain`). iceoryx2's part of a name never has a `_` that early: it is a
/// hash of 40 hex digits (then `_` or `.`), a decimal id (then `.`) or `node.`.
pub fn domain_prefix_of(name: &str) -> Option<&str> {
    let rest = name.strip_prefix("lbcs_")?;
    let hash = rest.get(..17)?;
    if !(hash.ends_with('_') && hash[..16].bytes().all(|b| b.is_ascii_hexdigit())) {
        return None;
    }
    let plain = "lbcs_".len() + 17;
    let after = &name[plain..];
    let domain_len = after
        .bytes()
        .take(17)
        .position(|b| !(b.is_ascii_lowercase() || b.is_ascii_digit()));
    match domain_len {
        Some(n @ 1..=16) if after.as_bytes()[n] == b'_' => Some(&name[..plain + n + 1]),
        _ => Some(&name[..plain]),
    }
}

/// Every file and socket (not directory) in the directories named above whose name passes
/// `wanted`.
fn scan(wanted: impl Fn(&str) -> bool) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = ["/dev/shm", NODES, SERVICES, ROOT_PATH]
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
            if wanted(&e.file_name().to_string_lossy()) && !e.path().is_dir() {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_names_its_domain_and_no_other() {
        let plain = "lbcs_088e7b07b539b883_";
        let hosted = "lbcs_088e7b07b539b883_a_";
        for (name, prefix) in [
            // /dev/shm: data, connections, the management segment.
            (
                "lbcs_088e7b07b539b883_0354a209029e7d094a819e2d4030ea331e6caaf0_1109194562657620744315993064273.data",
                Some(plain),
            ),
            (
                "lbcs_088e7b07b539b883_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt",
                Some(plain),
            ),
            // The root path, services and nodes.
            (
                "lbcs_088e7b07b539b883_554597425113261832527901885265.event",
                Some(plain),
            ),
            (
                "lbcs_088e7b07b539b883_5f449e7232863c26ca5e6dca5408b1b002abaf07.service",
                Some(plain),
            ),
            (
                "lbcs_088e7b07b539b883_475369262598911901952750125905.node_monitor",
                Some(plain),
            ),
            ("lbcs_088e7b07b539b883_node.details", Some(plain)),
            // The same files of domain `a`, and of a domain named by digits.
            (
                "lbcs_088e7b07b539b883_a_9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt",
                Some(hosted),
            ),
            ("lbcs_088e7b07b539b883_a_node.details", Some(hosted)),
            (
                "lbcs_088e7b07b539b883_7_node.details",
                Some("lbcs_088e7b07b539b883_7_"),
            ),
            // Not lbcs's.
            ("lbcs_088e7b07b539b88_node.details", None),
            ("lbcs_088e7b07b539b88x_node.details", None),
            ("iox2_088e7b07b539b883_node.details", None),
            ("lbcs_", None),
        ] {
            assert_eq!(domain_prefix_of(name), prefix, "{name}");
        }
    }
}
