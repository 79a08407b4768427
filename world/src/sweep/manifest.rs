//! `sweep.json`: what a sweep is — its identity, keys, values, seeds, chaos and shard — so
//! that `--resume` refuses to continue a different sweep in the same directory, `merge`
//! refuses shards of different sweeps, and the plot knows which columns were swept.

use std::path::Path;

use lbcs::error::Failure;
use serde::{Deserialize, Serialize};

use super::plan::{Plan, Shard};

pub const SWEEP_JSON: &str = "sweep.json";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyValues {
    pub key: String,
    pub values: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Fingerprint of the keys, values, seeds, chaos and every point's resolved scenario.
    pub identity: String,
    pub lbcs_version: String,
    /// The base scenario: a file, or the embedded paper scenario.
    pub scenario: String,
    pub keys: Vec<KeyValues>,
    pub seeds: Option<Vec<u64>>,
    pub chaos: Option<u32>,
    /// Points of the whole plan (rows of the complete table).
    pub points: usize,
    /// The share of the plan this directory holds (null: all of it).
    pub shard: Option<Shard>,
}

impl Manifest {
    pub fn of(plan: &Plan, shard: Option<Shard>) -> Manifest {
        Manifest {
            identity: plan.identity.clone(),
            lbcs_version: env!("CARGO_PKG_VERSION").to_string(),
            scenario: plan.source.clone(),
            keys: plan
                .dims
                .iter()
                .map(|d| KeyValues {
                    key: d.key.clone(),
                    values: d.texts.clone(),
                })
                .collect(),
            seeds: plan.seeds.clone(),
            chaos: plan.chaos,
            points: plan.points.len(),
            shard,
        }
    }

    /// The manifest in `dir`, None if there is none; an unreadable one is bad input.
    pub fn read(dir: &Path) -> Result<Option<Manifest>, Failure> {
        let path = dir.join(SWEEP_JSON);
        let Ok(text) = std::fs::read_to_string(&path) else {
            return Ok(None);
        };
        serde_json::from_str(&text).map(Some).map_err(|e| {
            Failure::bad_input(format!(
                "error: `{}` is not a sweep's manifest: {e}\n  fix: name a directory `lbcs-world sweep` wrote",
                path.display()
            ))
        })
    }

    pub fn write(&self, dir: &Path) -> Result<(), Failure> {
        lbcs::rundir::write_json(&dir.join(SWEEP_JSON), self)
    }

    /// `2/3` or `all`, for messages.
    pub fn share(&self) -> String {
        self.shard
            .map_or("all".into(), |s| format!("shard {}/{}", s.index, s.count))
    }
}
