//! The cleaner: what runs whose world is gone left on this machine, and its removal
//! (`docs/design.md` §7.1, *Clean-up*).
//!
//! Each run has an iceoryx2 domain of its own, which nothing opens again once the run is over:
//! what its processes could not remove themselves — a world killed with SIGKILL along with its
//! children, children its stop ladder had to kill — would stay in /dev/shm and iceoryx2's root
//! path for ever. [`dead_runs`] finds it and removes it; every `lbcs-world run` calls it before
//! its own run, and so do `lbcs-world link`, `lbcs-monitor watch` and `lbcs-world clean`.
//! [`clear_domain`] does the same for the domain a process has just left (the world after its
//! stop ladder, `lbcs-world link` at its start and end).
//!
//! A run is dead when
//! - the run registry has its entry and its world is gone: its pid is dead or belongs to
//!   another process now (see [`runs::world_alive`]); or
//! - its domain has files but no entry in this user's registry (an entry an older lbcs
//!   removed, a world killed before it registered, the other hosts of a run spread over hosts,
//!   a registry in another directory), and nothing of it has changed for [`ORPHAN_QUIET`].
//!
//! Whatever says it is dead, a domain is left alone when
//! - iceoryx2 lists a node of it that is alive, inaccessible or in an undefined state;
//! - one of its files belongs to another user: the run is theirs (and the file theirs to
//!   remove);
//! - a node is being created in it: iceoryx2 lists a node only once its monitor is complete,
//!   so files of a node it does not list that are younger than [`CREATION_GRACE`] are taken
//!   for a process that is starting.
//!
//! The removal goes iceoryx2's way first, the cleanup of the domain's dead nodes; then every
//! file still named with the domain's prefix goes, its management segment (`*.global_mgmt`)
//! too — unless a live node or a new file appeared meanwhile; then the run's registry entry,
//! once nothing of the run is left.

use std::collections::BTreeSet;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use iceoryx2::prelude::*;

use super::domain::{Domain, cleanup_dead_nodes, config_with_prefix, prefix_for};
use super::leftovers::{self, NODES};
use super::types::Svc;
use crate::runs;

/// How long nothing of a domain that no registry entry names must have changed before it is
/// taken for dead: its run may be registered where this process does not look (another
/// registry directory), between the nodes of a process that starts and one that ends.
pub const ORPHAN_QUIET: Duration = Duration::from_secs(10);

/// How long the files of a node that iceoryx2 does not list yet are taken for a node being
/// created (node creation writes its details, then its monitor, within microseconds).
pub const CREATION_GRACE: Duration = Duration::from_secs(2);

/// Whether the cleaner removes what it finds or only says what it would remove.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Remove,
    DryRun,
}

/// What one dead run left: removed, or in a dry run to be removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadRun {
    /// The run's id, when the registry names it; None for a domain nobody registered.
    pub run_id: Option<String>,
    pub prefix: String,
    /// Files and sockets removed (to be removed), and their size.
    pub files: usize,
    pub bytes: u64,
    /// Files that could not be removed; the run's registry entry then stays for another try.
    pub stuck: usize,
}

impl DeadRun {
    /// `run ID (PREFIX)`, or `domain PREFIX (no registry entry)`.
    pub fn name(&self) -> String {
        match &self.run_id {
            Some(id) => format!("run {id} ({})", self.prefix),
            None => format!("domain {} (no registry entry)", self.prefix),
        }
    }
}

/// `run ID (PREFIX): N files, B bytes`.
impl std::fmt::Display for DeadRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {}",
            self.name(),
            files_and_bytes(self.files, self.bytes)
        )
    }
}

/// `N files, B bytes` (`1 file`).
pub fn files_and_bytes(files: usize, bytes: u64) -> String {
    format!("{}, {bytes} bytes", file_count(files))
}

/// `N files` (`1 file`).
pub fn file_count(n: usize) -> String {
    format!("{n} file{}", if n == 1 { "" } else { "s" })
}

/// Why the cleaner left a dead run's domain alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kept {
    /// iceoryx2 lists a node of it that is alive, inaccessible or in an undefined state.
    InUse,
    /// A file of it belongs to this other uid.
    OtherUser(u32),
    /// A node is being created in it.
    Starting,
    /// No registry entry names it and it changed within [`ORPHAN_QUIET`].
    Recent,
    /// Its prefix is no iceoryx2 prefix (no lbcs process made it).
    NotADomain,
}

impl Kept {
    /// Why, in words.
    pub fn reason(&self) -> String {
        match self {
            Kept::InUse => "a process is still in its domain".into(),
            Kept::OtherUser(uid) => format!("its files belong to uid {uid}"),
            Kept::Starting => "a process is joining its domain".into(),
            Kept::Recent => format!(
                "its domain changed less than {} s ago",
                ORPHAN_QUIET.as_secs()
            ),
            Kept::NotADomain => "its prefix is not an iceoryx2 prefix".into(),
        }
    }
}

/// A dead run of the registry whose domain the cleaner left alone; its entry stays.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LeftAlone {
    pub run_id: String,
    pub prefix: String,
    pub why: Kept,
}

/// Everything one pass of the cleaner did (or, in a dry run, would do).
#[derive(Debug, Default)]
pub struct Report {
    pub removed: Vec<DeadRun>,
    pub left_alone: Vec<LeftAlone>,
    /// Files of the registry that are no entry this lbcs can read, removed (to be removed).
    pub unreadable: Vec<PathBuf>,
}

/// Finds the runs of this machine whose world is gone, and removes (or with
/// [`Mode::DryRun`] lists) what they left: their domains and their registry entries. Domains
/// that no registry entry names go too, once quiet (see the module's rules); those it leaves
/// alone are not reported, since most are runs in progress registered elsewhere.
pub fn dead_runs(mode: Mode) -> Report {
    let mut report = Report::default();
    let mut domains = leftovers::domains_on_machine();
    for listed in runs::entries() {
        let Some(entry) = &listed.entry else {
            if mode == Mode::Remove {
                runs::unregister(&listed);
            }
            report.unreadable.push(listed.path.clone());
            continue;
        };
        let prefix = entry
            .iceoryx2_prefix
            .clone()
            .unwrap_or_else(|| prefix_for(&entry.run_id, None));
        let files = domains.remove(&prefix).unwrap_or_default();
        if runs::world_alive(entry) {
            continue;
        }
        match clear(&prefix, &files, mode, Rule::WorldGone) {
            Ok(found) => {
                if mode == Mode::Remove && found.stuck == 0 {
                    runs::unregister(&listed);
                }
                report.removed.push(DeadRun {
                    run_id: Some(entry.run_id.clone()),
                    ..found
                });
            }
            Err(why) => report.left_alone.push(LeftAlone {
                run_id: entry.run_id.clone(),
                prefix,
                why,
            }),
        }
    }
    for (prefix, files) in domains {
        match clear(&prefix, &files, mode, Rule::Unregistered) {
            Ok(found) => report.removed.push(found),
            Err(why) => tracing::debug!("left domain {prefix} alone: {}", why.reason()),
        }
    }
    report
}

/// Clears the domain this process has just left (or is about to enter): iceoryx2's cleanup
/// of its dead nodes, then, if no node of it is left (and none is being created), every file
/// still named with its prefix. Returns how many files went besides the dead nodes'.
pub fn clear_domain(domain: &Domain) -> usize {
    domain.cleanup_dead_nodes();
    let prefix = domain.prefix();
    match clear(
        prefix,
        &leftovers::domain_files(prefix),
        Mode::Remove,
        Rule::Own,
    ) {
        Ok(found) => found.files,
        Err(why) => {
            tracing::debug!("left the rest of domain {prefix}: {}", why.reason());
            0
        }
    }
}

/// What makes a domain dead to the cleaner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rule {
    /// The registry's entry of its run, whose world is gone.
    WorldGone,
    /// No registry entry names it: it must also have been quiet for [`ORPHAN_QUIET`].
    Unregistered,
    /// This process's own domain, which it has just left.
    Own,
}

/// Removes (or in a dry run measures) what the domain `prefix` left, whose files were
/// `files`, unless the module's rules keep it.
fn clear(prefix: &str, files: &[PathBuf], mode: Mode, rule: Rule) -> Result<DeadRun, Kept> {
    let before: Vec<FileState> = files.iter().filter_map(|p| FileState::of(p)).collect();
    let mut found = DeadRun {
        run_id: None,
        prefix: prefix.to_string(),
        files: before.len(),
        bytes: before.iter().map(|f| f.bytes).sum(),
        stuck: 0,
    };
    if before.is_empty() {
        return Ok(found);
    }
    if let Some(why) = kept_by_its_files(&before, rule) {
        return Err(why);
    }
    let config = config_with_prefix(prefix).map_err(|_| Kept::NotADomain)?;
    let census = Census::of(&config);
    if census.in_use {
        return Err(Kept::InUse);
    }
    if node_being_created(&before, &census) {
        return Err(Kept::Starting);
    }
    if mode == Mode::DryRun {
        return Ok(found);
    }
    cleanup_dead_nodes(&config);
    let now = leftovers::domain_files(prefix);
    let known: BTreeSet<&Path> = before.iter().map(|f| f.path.as_path()).collect();
    // A process entered the domain meanwhile (a run of the same id starting): its files stay.
    if Census::of(&config).in_use || now.iter().any(|p| !known.contains(p.as_path())) {
        return Err(Kept::InUse);
    }
    leftovers::remove_files(&now);
    let stuck: Vec<&FileState> = before.iter().filter(|f| f.exists()).collect();
    found.files -= stuck.len();
    found.bytes -= stuck.iter().map(|f| f.bytes).sum::<u64>();
    found.stuck = stuck.len();
    Ok(found)
}

/// What a domain's files alone say against removing it: another user's file, or (for a
/// domain no registry entry names) a recent change.
fn kept_by_its_files(files: &[FileState], rule: Rule) -> Option<Kept> {
    // SAFETY: geteuid cannot fail.
    let me = unsafe { libc::geteuid() };
    if let Some(f) = files.iter().find(|f| f.uid != me) {
        return Some(Kept::OtherUser(f.uid));
    }
    if rule == Rule::Unregistered && files.iter().any(|f| f.age() < ORPHAN_QUIET) {
        return Some(Kept::Recent);
    }
    None
}

/// Whether the domain has young files of a node iceoryx2 does not list: a node being created.
fn node_being_created(files: &[FileState], census: &Census) -> bool {
    files
        .iter()
        .any(|f| f.age() < CREATION_GRACE && f.node.is_some_and(|id| !census.nodes.contains(&id)))
}

/// The nodes iceoryx2 lists in a domain.
#[derive(Debug, Default)]
struct Census {
    /// The ids of every node listed, dead or not.
    nodes: BTreeSet<u128>,
    /// Whether one of them is alive, inaccessible or in an undefined state, or the nodes could
    /// not be listed at all (then they might be alive).
    in_use: bool,
}

impl Census {
    fn of(config: &Config) -> Census {
        let mut census = Census::default();
        let listed = Node::<Svc>::list(config, |state| {
            census.nodes.insert(state.node_id().value());
            if !matches!(state, NodeState::Dead(_)) {
                census.in_use = true;
            }
            CallbackProgression::Continue
        });
        census.in_use |= listed.is_err();
        census
    }
}

/// One file of a domain as the cleaner found it.
#[derive(Debug)]
struct FileState {
    path: PathBuf,
    bytes: u64,
    uid: u32,
    modified: SystemTime,
    /// The node it belongs to, for a file in iceoryx2's node directory: a monitor file
    /// (`<prefix><id>.node_monitor…`) or a file of the node's own directory (`<id>/…`).
    node: Option<u128>,
}

impl FileState {
    /// None if the file has gone meanwhile.
    fn of(path: &Path) -> Option<FileState> {
        let meta = path.symlink_metadata().ok()?;
        Some(FileState {
            path: path.to_path_buf(),
            bytes: meta.len(),
            uid: meta.uid(),
            modified: meta.modified().unwrap_or(SystemTime::UNIX_EPOCH),
            node: node_of(path),
        })
    }

    fn age(&self) -> Duration {
        SystemTime::now()
            .duration_since(self.modified)
            .unwrap_or(Duration::ZERO)
    }

    fn exists(&self) -> bool {
        self.path.symlink_metadata().is_ok()
    }
}

fn node_of(path: &Path) -> Option<u128> {
    let dir = path.parent()?;
    if dir == Path::new(NODES) {
        let name = path.file_name()?.to_str()?;
        let rest = &name[leftovers::domain_prefix_of(name)?.len()..];
        return rest.split('.').next()?.parse().ok();
    }
    if dir.parent()? == Path::new(NODES) {
        return dir.file_name()?.to_str()?.parse().ok();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::Participant;

    #[test]
    fn node_files_name_their_node() {
        let prefix = "lbcs_088e7b07b539b883_";
        let at = |p: String| node_of(Path::new(&p));
        assert_eq!(
            at(format!(
                "{NODES}/{prefix}475369262598911901952750125905.node_monitor_context"
            )),
            Some(475_369_262_598_911_901_952_750_125_905)
        );
        assert_eq!(
            at(format!(
                "{NODES}/316912937514922101991224116049/{prefix}node.details"
            )),
            Some(316_912_937_514_922_101_991_224_116_049)
        );
        assert_eq!(
            at(format!("/dev/shm/{prefix}node.0_10_0.global_mgmt")),
            None
        );
    }

    /// A domain with a live node is never touched; once its last node has gone, what is left
    /// (its management segment) goes.
    #[test]
    fn a_live_domain_is_left_alone_and_an_empty_one_cleared() {
        let run_id = format!("cleanup-unit-{}", std::process::id());
        let domain = Domain::new(&run_id, None).expect("domain");
        let me = Participant::new(&domain, "lbcs-cleanup-test").expect("node");
        let files = leftovers::domain_files(domain.prefix());
        assert!(files.len() >= 3, "a node has files: {files:?}");
        for rule in [Rule::WorldGone, Rule::Own] {
            for mode in [Mode::DryRun, Mode::Remove] {
                assert_eq!(clear(domain.prefix(), &files, mode, rule), Err(Kept::InUse));
            }
        }
        assert_eq!(
            clear(domain.prefix(), &files, Mode::Remove, Rule::Unregistered),
            Err(Kept::Recent),
            "a domain nobody registered must be quiet first"
        );
        assert_eq!(leftovers::domain_files(domain.prefix()), files);
        drop(me);
        let left = leftovers::domain_files(domain.prefix());
        assert!(!left.is_empty(), "iceoryx2 keeps the management segment");
        let dry = clear(domain.prefix(), &left, Mode::DryRun, Rule::WorldGone).expect("dry");
        assert_eq!((dry.files, dry.stuck), (left.len(), 0));
        assert_eq!(leftovers::domain_files(domain.prefix()), left, "a dry run");
        assert_eq!(clear_domain(&domain), left.len());
        assert!(leftovers::files_with_prefix(domain.prefix()).is_empty());
    }
}
