//! `--round-times`: what each round cost, for `lbcs-world bench`.

use std::time::Duration;

use lbcs::error::Failure;

/// Wall time between successive publications (what a round costs, waits included) and the
/// part of it spent waiting for the horizon and the peers' states: the rest is the agent's
/// own work, which tells a slow CPU from a slow exchange.
pub struct RoundTimes {
    last: std::time::Instant,
    waited_ns: u64,
    /// (lap, wait in it), ns.
    laps: Vec<(u64, u64)>,
}

impl RoundTimes {
    pub fn new(rounds: u64) -> Self {
        RoundTimes {
            last: std::time::Instant::now(),
            waited_ns: 0,
            laps: Vec::with_capacity(rounds.min(1 << 22) as usize),
        }
    }

    pub fn waited(&mut self, d: Duration) {
        self.waited_ns += d.as_nanos() as u64;
    }

    pub fn lap(&mut self) {
        let now = std::time::Instant::now();
        let ns = now.duration_since(self.last).as_nanos() as u64;
        if self.laps.len() < self.laps.capacity() {
            self.laps.push((ns, self.waited_ns.min(ns)));
        }
        self.waited_ns = 0;
        self.last = now;
    }

    /// The laps in round order, one per line for `lbcs-world bench`: the lap and the part of
    /// it spent waiting, both in ns.
    pub fn write(&self, path: &std::path::Path) -> Result<(), Failure> {
        let text: String = self
            .laps
            .iter()
            .map(|(ns, waited)| format!("{ns} {waited}\n"))
            .collect();
        std::fs::write(path, text).map_err(|e| lbcs::error::io_failure("write", path, e))
    }

    pub fn report(&self, name: &str) {
        if self.laps.is_empty() {
            return;
        }
        let mut sorted: Vec<u64> = self.laps.iter().map(|&(ns, _)| ns).collect();
        sorted.sort_unstable();
        let q = |f: f64| sorted[((sorted.len() - 1) as f64 * f) as usize] / 1000;
        tracing::info!(
            "agent `{name}`: {} rounds; round time median {} µs, p99 {} µs, max {} µs",
            sorted.len(),
            q(0.5),
            q(0.99),
            q(1.0)
        );
    }
}
