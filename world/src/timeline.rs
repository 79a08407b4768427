//! `lbcs-world run --trace`: the world's own track of the run's timeline (start-up, the run,
//! the stop, and the horizon as it moves), and the merge of every process's track into the
//! run directory's `trace.json` (see `lbcs::trace`).

use std::path::{Path, PathBuf};

use lbcs::error::{Failure, io_failure};
use lbcs::trace::{PARTS_DIR, Track, merge, now_ns};

/// The world's timestamps of a traced run.
pub struct Timeline {
    parts: PathBuf,
    started: u64,
    go: Option<u64>,
    stopping: Option<u64>,
    /// (when, horizon): every move of the horizon.
    horizons: Vec<(u64, u64)>,
}

impl Timeline {
    /// A timeline of the run writing into `out`, from now; creates the parts directory that
    /// the monitor and the agents write their tracks into.
    pub fn start(out: &Path) -> Result<Self, Failure> {
        let parts = out.join(PARTS_DIR);
        // Parts of an earlier traced run in the same place must not join this one.
        let _ = std::fs::remove_dir_all(&parts);
        std::fs::create_dir_all(&parts).map_err(|e| io_failure("create directory", &parts, e))?;
        Ok(Timeline {
            parts,
            started: now_ns(),
            go: None,
            stopping: None,
            horizons: Vec::new(),
        })
    }

    /// Where the children write their tracks (their `--trace`).
    pub fn parts_dir(&self) -> &Path {
        &self.parts
    }

    pub fn go(&mut self, horizon: u64) {
        let now = now_ns();
        self.go = Some(now);
        self.horizons.push((now, horizon));
    }

    pub fn horizon(&mut self, horizon: u64) {
        self.horizons.push((now_ns(), horizon));
    }

    /// The stop command goes out.
    pub fn stopping(&mut self) {
        self.stopping = Some(now_ns());
    }

    /// Every child has exited: the world's track joins the others in `trace.json`; its size
    /// in bytes.
    pub fn finish(self, out: &Path) -> Result<u64, Failure> {
        let now = now_ns();
        let mut track = Track::new("world", 0);
        let go = self.go.unwrap_or(now);
        let stopping = self.stopping.unwrap_or(now);
        track.span("start-up", self.started, go, None);
        if self.go.is_some() {
            track.span("run", go, stopping, None);
        }
        track.span("stop", stopping, now, None);
        for &(at, horizon) in &self.horizons {
            track.counter("horizon", at, horizon as f64);
        }
        merge(out, &track)
    }
}
