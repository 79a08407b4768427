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

/// One lap of a bench peer: from one publication to the next, and whether the round in
/// between went to sleep in the kernel until a peer's state came.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lap {
    pub ns: u64,
    pub slept: bool,
}

/// One round of an agent, as `lbcs-agent --round-times` writes it: the lap (from one
/// publication to the next) and the part of it the agent spent waiting for the horizon and
/// its peers' states. The rest is the agent's own work: evaluating its swarm, integrating,
/// publishing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentLap {
    pub ns: u64,
    pub waited_ns: u64,
    /// The agent's sleeps in the kernel during the wait, each ended by a wake-up.
    pub sleeps: u32,
}

impl AgentLap {
    pub fn work_ns(&self) -> u64 {
        self.ns - self.waited_ns
    }
}

/// Reads a file of laps, one per line: nanoseconds, then the fields that `second` reads.
fn read_columns<T>(
    path: &std::path::Path,
    second: impl Fn(u64, &str) -> Option<T>,
) -> Result<Vec<T>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read `{}`: {e}", path.display()))?;
    text.lines()
        .map(|line| {
            // The first column, then the rest of the line for `second` to read.
            let parsed = line
                .trim()
                .split_once(' ')
                .and_then(|(ns, rest)| ns.parse().ok().and_then(|ns| second(ns, rest.trim())));
            parsed.ok_or_else(|| format!("`{}`: `{line}` is not a lap", path.display()))
        })
        .collect()
}

/// Reads a bench peer's laps, one per line: nanoseconds, then 1 or 0 for a round that slept
/// or did not; the warm-up is dropped.
pub fn read_laps(path: &std::path::Path) -> Result<Vec<Lap>, String> {
    let laps = read_columns(path, |ns, slept| match slept {
        "1" => Some(Lap { ns, slept: true }),
        "0" => Some(Lap { ns, slept: false }),
        _ => None,
    })?;
    Ok(laps[warmup(laps.len())..].to_vec())
}

/// Reads an agent's rounds (see [`AgentLap`]), one per line: the lap and the wait in it, in
/// nanoseconds; all of them, the first too.
pub fn read_agent_laps(path: &std::path::Path) -> Result<Vec<AgentLap>, String> {
    read_columns(path, |ns, rest| {
        let mut fields = rest.split_whitespace();
        let waited_ns = fields.next()?.parse().ok().filter(|&w| w <= ns)?;
        let sleeps = fields.next()?.parse().ok()?;
        Some(AgentLap {
            ns,
            waited_ns,
            sleeps,
        })
    })
}

/// Reads an agent's rounds and records all laps but the warm-up.
pub fn record_agent_file(rec: &mut Recorder, path: &std::path::Path) -> Result<usize, String> {
    let laps = read_agent_laps(path)?;
    let laps = &laps[warmup(laps.len())..];
    for lap in laps {
        rec.record(lap.ns);
    }
    Ok(laps.len())
}

/// How one transport's rounds split between those that slept until a peer's state came and
/// those that found it there. In a lockstep of two peers that sleep rather than spin the two
/// alternate: the woken peer finds the state the other published before it slept, does a
/// round without a sleep, and sleeps in the next. About half the rounds then sleep, and a
/// median falls among the sleeps or among the rounds without, depending on which half is
/// the larger by a few rounds; two successive laps hold one wake-up each, and their median
/// does not depend on the split.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct LapSplit {
    pub rounds: u64,
    /// Share of the rounds that slept.
    pub slept_share: f64,
    /// Share of successive pairs of rounds of which exactly one slept.
    pub alternation: f64,
    /// Median lap of the rounds that slept, and of those that did not (None: there were none).
    pub slept_median_us: Option<f64>,
    pub awake_median_us: Option<f64>,
    /// Median of the means of two successive laps.
    pub pair_median_us: f64,
}

/// Collects the laps of one or more peers for a [`LapSplit`].
#[derive(Debug)]
pub struct SplitRecorder {
    slept: Recorder,
    awake: Recorder,
    pairs: Recorder,
    successive: u64,
    switches: u64,
}

impl SplitRecorder {
    pub fn new() -> Self {
        SplitRecorder {
            slept: Recorder::new(),
            awake: Recorder::new(),
            pairs: Recorder::new(),
            successive: 0,
            switches: 0,
        }
    }

    /// Records one peer's laps, in order.
    pub fn record(&mut self, laps: &[Lap]) {
        for lap in laps {
            if lap.slept {
                self.slept.record(lap.ns);
            } else {
                self.awake.record(lap.ns);
            }
        }
        for pair in laps.windows(2) {
            self.pairs.record((pair[0].ns + pair[1].ns) / 2);
            self.successive += 1;
            if pair[0].slept != pair[1].slept {
                self.switches += 1;
            }
        }
    }

    pub fn summary(&self) -> Option<LapSplit> {
        let (slept, awake) = (self.slept.hist.len(), self.awake.hist.len());
        let rounds = slept + awake;
        let pairs = self.pairs.summary()?;
        Some(LapSplit {
            rounds,
            slept_share: slept as f64 / rounds as f64,
            alternation: self.switches as f64 / self.successive as f64,
            slept_median_us: self.slept.summary().map(|l| l.median_us),
            awake_median_us: self.awake.summary().map(|l| l.median_us),
            pair_median_us: pairs.median_us,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lap(ns: u64, slept: bool) -> Lap {
        Lap { ns, slept }
    }

    #[test]
    fn alternating_rounds_put_the_median_on_the_larger_half_and_the_pairs_between() {
        // 51 sleeps of 10 µs and 50 rounds without of 2 µs, alternating.
        let laps: Vec<Lap> = (0..101)
            .map(|i| lap(if i % 2 == 0 { 10_000 } else { 2_000 }, i % 2 == 0))
            .collect();
        let mut rec = Recorder::new();
        for l in &laps {
            rec.record(l.ns);
        }
        let mut split = SplitRecorder::new();
        split.record(&laps);
        let s = split.summary().unwrap();
        assert_eq!(s.rounds, 101);
        assert!((s.slept_share - 51.0 / 101.0).abs() < 1e-12);
        assert_eq!(s.alternation, 1.0);
        assert!((rec.summary().unwrap().median_us - 10.0).abs() < 0.01);
        assert!((s.slept_median_us.unwrap() - 10.0).abs() < 0.01);
        assert!((s.awake_median_us.unwrap() - 2.0).abs() < 0.01);
        assert!((s.pair_median_us - 6.0).abs() < 0.01);
    }

    #[test]
    fn rounds_that_never_sleep_have_no_sleep_median_and_no_alternation() {
        let laps: Vec<Lap> = (0..20).map(|i| lap(1_000 + i, false)).collect();
        let mut split = SplitRecorder::new();
        split.record(&laps);
        let s = split.summary().unwrap();
        assert_eq!((s.slept_share, s.alternation), (0.0, 0.0));
        assert_eq!(s.slept_median_us, None);
        assert!(s.awake_median_us.is_some());
    }

    #[test]
    fn lap_files_of_peers_and_of_agents_read_back_and_bad_lines_are_refused() {
        let dir = std::env::temp_dir().join(format!("lbcs-laps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str, body: &str| {
            let f = dir.join(name);
            std::fs::write(&f, body).unwrap();
            f
        };
        let body: String = (0..40)
            .map(|i| format!("{} {}\n", 100 + i, i % 2))
            .collect();
        let laps = read_laps(&file("peer", &body)).unwrap();
        assert_eq!(laps.len(), 30, "the first 10 are warm-up");
        assert_eq!(laps[0], lap(110, false));
        assert_eq!(laps[1], lap(111, true));

        let agent = read_agent_laps(&file("agent", "700 200 1\n500 0 0\n")).unwrap();
        assert_eq!(
            agent,
            [
                AgentLap {
                    ns: 700,
                    waited_ns: 200,
                    sleeps: 1
                },
                AgentLap {
                    ns: 500,
                    waited_ns: 0,
                    sleeps: 0
                }
            ]
        );
        let err = read_agent_laps(&file("agent2", "700 200\n")).unwrap_err();
        assert!(err.contains("is not a lap"), "{err}");
        assert_eq!(agent[0].work_ns(), 500);

        for (name, body) in [("one", "7\n"), ("flag", "7 2\n"), ("three", "7 1 1\n")] {
            let err = read_laps(&file(name, body)).unwrap_err();
            assert!(err.contains("is not a lap"), "{err}");
        }
        // An agent cannot have waited longer than its round.
        let err = read_agent_laps(&file("long", "7 8\n")).unwrap_err();
        assert!(err.contains("`7 8` is not a lap"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
