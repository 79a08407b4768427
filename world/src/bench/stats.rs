//! Latency statistics from an HDR histogram (nanosecond resolution, 3 significant digits).

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Median, tail percentiles and extremes of one latency measurement, in microseconds.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Latency {
    pub samples: u64,
    pub min_us: f64,
    pub median_us: f64,
    /// The mean: in a pipelined lockstep run (window > 1) rounds come in bursts, and the mean
    /// is the reciprocal of the rate, which the median is not.
    pub mean_us: f64,
    pub p99_us: f64,
    #[serde(rename = "p99_9_us")]
    pub p999_us: f64,
    pub max_us: f64,
}

/// Collects latencies in nanoseconds.
#[derive(Debug)]
pub struct Recorder {
    hist: Histogram<u64>,
}

impl Recorder {
    pub fn new() -> Self {
        // 1 ns to 100 s: any round or trip this bench can see.
        let hist = Histogram::new_with_bounds(1, 100_000_000_000, 3)
            .expect("constant histogram bounds are valid");
        Recorder { hist }
    }

    pub fn record(&mut self, ns: u64) {
        // `saturating_record` clamps instead of failing on values beyond the bounds.
        self.hist.saturating_record(ns.max(1));
    }

    pub fn summary(&self) -> Option<Latency> {
        if self.hist.is_empty() {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        Some(Latency {
            samples: self.hist.len(),
            min_us: us(self.hist.min()),
            median_us: us(self.hist.value_at_quantile(0.5)),
            mean_us: self.hist.mean() / 1000.0,
            p99_us: us(self.hist.value_at_quantile(0.99)),
            p999_us: us(self.hist.value_at_quantile(0.999)),
            max_us: us(self.hist.max()),
        })
    }
}

/// Rounds to drop at the start of a series: process start-up, page faults, caches.
pub fn warmup(total: usize) -> usize {
    (total / 10).max(10).min(total / 2)
}

/// Reads a file of nanosecond laps (one per line, as `lbcs-agent --round-times` and the bench
/// peers write them) and records all but the warm-up.
pub fn record_file(rec: &mut Recorder, path: &std::path::Path) -> Result<usize, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read `{}`: {e}", path.display()))?;
    let laps: Vec<u64> = text
        .lines()
        .map(|l| l.trim().parse::<u64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{}` holds a non-number: {e}", path.display()))?;
    let skip = warmup(laps.len());
    for &ns in &laps[skip..] {
        rec.record(ns);
    }
    Ok(laps.len() - skip)
}
