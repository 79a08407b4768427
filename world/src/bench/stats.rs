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

/// One lap of a peer: from one publication to the next, and whether the round in between
/// went to sleep in the kernel until a peer's state came.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lap {
    pub ns: u64,
    /// None where the file does not say (`lbcs-agent --round-times` writes laps only).
    pub slept: Option<bool>,
}

/// Reads a file of laps, one per line: nanoseconds, then optionally 1 or 0 for a round that
/// slept or did not (as the bench peers write them); the warm-up is dropped.
pub fn read_laps(path: &std::path::Path) -> Result<Vec<Lap>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read `{}`: {e}", path.display()))?;
    let bad = |line: &str| format!("`{}`: `{line}` is not a lap", path.display());
    let laps: Vec<Lap> = text
        .lines()
        .map(|line| {
            let mut fields = line.split_whitespace();
            let ns = fields
                .next()
                .and_then(|f| f.parse().ok())
                .ok_or_else(|| bad(line))?;
            let slept = match fields.next() {
                None => None,
                Some("1") => Some(true),
                Some("0") => Some(false),
                Some(_) => return Err(bad(line)),
            };
            Ok(Lap { ns, slept })
        })
        .collect::<Result<_, _>>()?;
    let skip = warmup(laps.len());
    Ok(laps[skip..].to_vec())
}

/// Reads a file of laps (see [`read_laps`]) and records all but the warm-up.
pub fn record_file(rec: &mut Recorder, path: &std::path::Path) -> Result<usize, String> {
    let laps = read_laps(path)?;
    for lap in &laps {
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

    /// Records one peer's laps, in order; every lap must say whether it slept.
    pub fn record(&mut self, laps: &[Lap]) -> Result<(), String> {
        for lap in laps {
            match lap.slept {
                Some(true) => self.slept.record(lap.ns),
                Some(false) => self.awake.record(lap.ns),
                None => return Err("a lap does not say whether its round slept".into()),
            }
        }
        for pair in laps.windows(2) {
            self.pairs.record((pair[0].ns + pair[1].ns) / 2);
            self.successive += 1;
            if pair[0].slept != pair[1].slept {
                self.switches += 1;
            }
        }
        Ok(())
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
        Lap {
            ns,
            slept: Some(slept),
        }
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
        split.record(&laps).unwrap();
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
        split.record(&laps).unwrap();
        let s = split.summary().unwrap();
        assert_eq!((s.slept_share, s.alternation), (0.0, 0.0));
        assert_eq!(s.slept_median_us, None);
        assert!(s.awake_median_us.is_some());
    }

    #[test]
    fn laps_without_a_sleep_flag_are_refused_for_a_split() {
        let mut split = SplitRecorder::new();
        assert!(split.record(&[Lap { ns: 5, slept: None }]).is_err());
    }

    #[test]
    fn lap_files_with_and_without_the_flag_read_back() {
        let dir = std::env::temp_dir().join(format!("lbcs-laps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (with, without, bad) = (dir.join("a"), dir.join("b"), dir.join("c"));
        let body: String = (0..40)
            .map(|i| format!("{} {}\n", 100 + i, i % 2))
            .collect();
        std::fs::write(&with, body).unwrap();
        std::fs::write(&without, "7\n8\n9\n").unwrap();
        std::fs::write(&bad, "7 2\n").unwrap();
        let laps = read_laps(&with).unwrap();
        assert_eq!(laps.len(), 30, "the first 10 are warm-up");
        assert_eq!(laps[0], lap(110, false));
        assert_eq!(laps[1], lap(111, true));
        assert!(
            read_laps(&without)
                .unwrap()
                .iter()
                .all(|l| l.slept.is_none())
        );
        assert!(read_laps(&bad).unwrap_err().contains("is not a lap"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
