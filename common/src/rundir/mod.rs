//! The run directory of DESIGN §8, one module per concern:
//! - `files`: the name of every file in it, and the CSV headers;
//! - `inputs`: `inputs.csv`, what every agent computed each step with (for replay);
//! - `log`: [`RunLog`], the CSV logs and events written step by step (the reference and the
//!   monitor both log through it, so their files agree byte for byte when their inputs do);
//! - `resume`: a lost monitor's logs cut back and reopened for its successor;
//! - `summary`: `summary.json`, the verdict and what the logs found;
//! - `meta`: `meta.json`, host names, timestamps and the default run directory.

pub mod files;
mod inputs;
mod log;
mod meta;
mod resume;
mod summary;

use std::path::Path;

use serde::Serialize;

use crate::error::{Failure, io_failure};

pub use inputs::{InputRow, InputsLog, read_inputs};
pub use log::{Mismatch, RunLog, StepCheck, json_number, num};
pub use meta::{Meta, default_run_dir, hostname, utc_timestamp};
pub use resume::ResumePoint;
pub use summary::{Clearances, Closest, Outcome, RunEnd, Summary, Verdict};

/// Writes pretty JSON plus a newline.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), Failure> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| Failure::runtime(format!("cannot encode `{}`: {e}", path.display())))?;
    text.push('\n');
    std::fs::write(path, text).map_err(|e| io_failure("write", path, e))
}
