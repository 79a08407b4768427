//! The dev profile optimises the dependencies that the tests' processes run hot by name, and
//! leaves every other dependency unoptimised (`Cargo.toml`, `[profile.dev.package]`). A crate
//! that a lock-file change adds lands on the unoptimised side, which only costs speed; these
//! tests make sure that no runtime crate of iceoryx2 — the transport every round of every test
//! run goes through — lands there unnoticed, and that the list names nothing that is gone.

use std::collections::BTreeSet;
use std::path::Path;

fn workspace_file(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The packages of `Cargo.lock`.
fn locked_packages() -> BTreeSet<String> {
    workspace_file("Cargo.lock")
        .lines()
        .filter_map(|l| l.strip_prefix("name = \""))
        .map(|n| n.trim_end_matches('"').to_string())
        .collect()
}

/// The packages `[profile.dev.package]` gives an opt-level of 1 or more.
fn optimised_packages() -> BTreeSet<String> {
    let toml = workspace_file("Cargo.toml");
    let section = toml
        .split("\n[profile.dev.package]\n")
        .nth(1)
        .expect("Cargo.toml has a [profile.dev.package] table");
    let section = section.split("\n[").next().unwrap_or(section);
    section
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| l.split_once('='))
        .filter(|(_, v)| v.contains("opt-level = 2") || v.contains("opt-level = 3"))
        .map(|(k, _)| k.trim().trim_matches('"').to_string())
        .collect()
}

/// iceoryx2's crates that run only at build time, or only to set up the `tunnel` feature's
/// link (its relay loop, `iceoryx2-link-tunnel`, is hot and named).
const ICEORYX2_COLD: [&str; 5] = [
    "iceoryx2-bb-derive-macros",
    "iceoryx2-integrations-zenoh-link-carrier",
    "iceoryx2-link",
    "iceoryx2-link-backend",
    "iceoryx2-link-carrier",
];

#[test]
fn every_runtime_crate_of_iceoryx2_is_optimised() {
    let optimised = optimised_packages();
    let missing: Vec<String> = locked_packages()
        .into_iter()
        .filter(|p| p.starts_with("iceoryx2") && !ICEORYX2_COLD.contains(&p.as_str()))
        .filter(|p| !optimised.contains(p))
        .collect();
    assert!(
        missing.is_empty(),
        "Cargo.lock has iceoryx2 crates that [profile.dev.package] leaves unoptimised: {missing:?}\n  fix: add `{} = {{ opt-level = 2 }}` (or list the crate in ICEORYX2_COLD if it runs only at build time or in the link)",
        missing.first().map_or("", String::as_str)
    );
}

#[test]
fn the_optimised_crates_are_all_in_the_lock_file() {
    let locked = locked_packages();
    let stale: Vec<String> = optimised_packages()
        .into_iter()
        .filter(|p| !locked.contains(p))
        .collect();
    assert!(
        stale.is_empty(),
        "[profile.dev.package] names crates that Cargo.lock no longer has: {stale:?}"
    );
}
