//! `meta.json`, and the names and times that go into a run directory.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::scenario::Resolved;

/// `meta.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Meta {
    pub run_id: String,
    pub version: String,
    pub mode: String,
    pub command_line: Vec<String>,
    pub host: String,
    pub start_time: String,
    pub scenario: String,
    pub integrator: String,
    pub dt: f64,
    pub swarms: usize,
    pub individuals: usize,
    /// The iceoryx2 `global.prefix` of a distributed run's domain (for `iox2` and other
    /// outside tools); absent for a reference run, which has none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iceoryx2_prefix: Option<String>,
    /// The iceoryx2 `global.root-path` of that domain (`lbcs::transport::leftovers::ICEORYX2_ROOT_PATH`,
    /// not iceoryx2's default): outside tools need it with the prefix.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iceoryx2_root_path: Option<String>,
    /// How a distributed run's agents and monitor are woken: `doorbells` (every process
    /// spawned by the world on one host, see `doorbell`) or `iceoryx2 events`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wake_ups: Option<String>,
    /// Where a distributed run's agents read their peers' states: `state board` (a lockstep
    /// with doorbells, see `board`) or `subscriptions` (iceoryx2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peer_states: Option<String>,
    /// Where a distributed run's spawned agents ran: `spread` (one CPU each), `pack` (all on
    /// one CPU) or `scheduler` (not pinned); `lbcs-world run --placement`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub placement: Option<String>,
    /// How many agent processes served a distributed run's spawned swarms: one per swarm, or
    /// fewer where each served several (`lbcs-world run --swarms-per-agent`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent_processes: Option<usize>,
}

impl Meta {
    pub fn new(run_id: &str, mode: &str, resolved: &Resolved) -> Self {
        Meta {
            run_id: run_id.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            mode: mode.to_string(),
            command_line: std::env::args().collect(),
            host: hostname(),
            start_time: utc_timestamp(std::time::SystemTime::now(), true),
            scenario: resolved.scenario.name.clone(),
            integrator: resolved.scenario.time.integrator.name().to_string(),
            dt: resolved.scenario.time.dt,
            swarms: resolved.model.swarm_count(),
            individuals: resolved.model.individual_count(),
            iceoryx2_prefix: None,
            iceoryx2_root_path: None,
            wake_ups: None,
            peer_states: None,
            placement: None,
            agent_processes: None,
        }
    }
}

pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// UTC time as `2026-12-14T18:29:13Z` (`iso`) or `20261214T182913Z` (for directory names).
pub fn utc_timestamp(t: std::time::SystemTime, iso: bool) -> String {
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let (hh, mm, ss) = (rem / 3600, rem / 60 % 60, rem % 60);
    if iso {
        format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
    } else {
        format!("{y:04}{m:02}{d:02}T{hh:02}{mm:02}{ss:02}Z")
    }
}

/// `runs/<name>-<UTC timestamp>` under the current directory, made unique if it exists.
pub fn default_run_dir(name: &str) -> PathBuf {
    let base = PathBuf::from("runs").join(format!(
        "{name}-{}",
        utc_timestamp(std::time::SystemTime::now(), false)
    ));
    if !base.exists() {
        return base;
    }
    (2..)
        .map(|i| PathBuf::from(format!("{}-{i}", base.display())))
        .find(|p| !p.exists())
        .unwrap_or(base)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps() {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_797_272_953);
        assert_eq!(utc_timestamp(t, true), "2026-12-14T18:29:13Z");
        assert_eq!(utc_timestamp(t, false), "20261214T182913Z");
        // A leap day and the epoch.
        let leap = std::time::UNIX_EPOCH + std::time::Duration::from_secs(951_782_400);
        assert_eq!(utc_timestamp(leap, true), "2000-02-29T00:00:00Z");
        assert_eq!(
            utc_timestamp(std::time::UNIX_EPOCH, true),
            "1970-01-01T00:00:00Z"
        );
    }
}
