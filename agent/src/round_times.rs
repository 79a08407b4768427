//! What each round cost: the timestamps of its phases, kept in memory while the rounds go —
//! written when the agent stops as laps for `lbcs-world bench` (`--round-times`), and while
//! the rounds go as this agent's track of the run's timeline (`--trace`, by the
//! [`TraceWriter`]'s thread; see `lbcs::trace`).

use std::path::Path;
use std::sync::Arc;

use lbcs::affinity::SavedMask;
use lbcs::error::Failure;
use lbcs::trace::{Track, now_ns, part_path};

use crate::trace_writer::{BATCH, Slots, TraceWriter};

/// One round's timestamps (CLOCK_MONOTONIC, ns), in the order of the round: its own share of
/// the evaluation from `begin`, the wait for its inputs from `waiting` to `ready`, the rest of
/// the evaluation and the integration up to `computed`, the publish up to `end`.
#[derive(Debug, Clone, Copy, Default)]
pub struct RoundStamps {
    round: u64,
    begin: u64,
    waiting: u64,
    ready: u64,
    computed: u64,
    end: u64,
    /// Whether the round ended with a published state (the last round, a dropped one and a
    /// round of a finished agent publish none).
    published: bool,
    /// The times the agent went to sleep in the kernel during the round's wait, each ended
    /// by a wake-up (a ring, a signal or a timeout).
    sleeps: u32,
}

/// The rounds' timestamps; empty (and free) unless the times are asked for.
pub struct RoundTimes {
    created: u64,
    current: RoundStamps,
    slots: Arc<Slots>,
    /// Slots filled.
    filled: usize,
    /// `--trace`: the thread that writes the track while the rounds go.
    writer: Option<TraceWriter>,
}

impl RoundTimes {
    /// Room for `rounds` rounds if `record`, else for none: an agent whose times nobody
    /// reads neither allocates nor reads the clock for them.
    pub fn new(rounds: u64, record: bool) -> Self {
        let room = if record {
            rounds.min(1 << 22) as usize
        } else {
            0
        };
        RoundTimes {
            created: now_ns(),
            current: RoundStamps::default(),
            slots: Arc::new(Slots::new(room)),
            filled: 0,
            writer: None,
        }
    }

    /// Writes this agent's track (`agent <swarm>`, `order`-th in the timeline) into the parts
    /// directory `dir` while the rounds go, from a thread on the CPUs of `cpus`.
    pub fn traced_into(
        mut self,
        dir: &Path,
        swarm: &str,
        order: u32,
        cpus: Option<SavedMask>,
    ) -> Result<Self, Failure> {
        let path = part_path(dir, &format!("agent-{swarm}"));
        let mut track = Track::new(&format!("agent {swarm}"), order);
        // About 5 events of under 100 bytes a round, a batch at a time.
        track.reserve(BATCH * 5 * 100);
        self.writer = Some(TraceWriter::start(
            Arc::clone(&self.slots),
            path,
            track,
            cpus,
        )?);
        Ok(self)
    }

    fn recording(&self) -> bool {
        self.filled < self.slots.room()
    }

    fn rounds(&self) -> &[RoundStamps] {
        self.slots.filled(self.filled)
    }

    /// A round begins (before its own share of the evaluation).
    pub fn begin(&mut self, round: u64) {
        if self.recording() {
            let now = now_ns();
            self.current = RoundStamps {
                round,
                begin: now,
                waiting: now,
                ready: now,
                computed: now,
                end: now,
                published: false,
                sleeps: 0,
            };
        }
    }

    /// The wait for the inputs begins.
    pub fn waiting(&mut self) {
        if self.recording() {
            self.current.waiting = now_ns();
        }
    }

    /// The inputs are in, after `sleeps` sleeps in the kernel.
    pub fn ready(&mut self, sleeps: u64) {
        if self.recording() {
            self.current.ready = now_ns();
            self.current.sleeps = sleeps.min(u32::MAX as u64) as u32;
        }
    }

    /// The evaluation and the integration are done; the publish (if any) follows.
    pub fn computed(&mut self) {
        if self.recording() {
            self.current.computed = now_ns();
        }
    }

    /// The round is over, with a published state or without.
    pub fn end(&mut self, published: bool) {
        if self.recording() {
            self.current.end = now_ns();
            self.current.published = published;
            self.slots.fill(self.filled, self.current);
            self.filled += 1;
            if let Some(writer) = &self.writer
                && self.filled.is_multiple_of(BATCH)
            {
                writer.hand_over(self.filled);
            }
        }
    }

    /// The published rounds' laps: the time since the previous publication (the first since
    /// the agent started its rounds) and the part of it spent waiting for the horizon and the
    /// peers' states, both in ns, and the sleeps of that wait.
    fn laps(&self) -> impl Iterator<Item = (u64, u64, u32)> + '_ {
        let mut last = self.created;
        self.rounds().iter().filter(|r| r.published).map(move |r| {
            let lap = r.end.saturating_sub(last);
            last = r.end;
            (lap, r.ready.saturating_sub(r.waiting).min(lap), r.sleeps)
        })
    }

    /// The laps, one per line, for `lbcs-world bench`: the lap and its wait, both in ns.
    pub fn write_laps(&self, path: &Path) -> Result<(), Failure> {
        let text: String = self
            .laps()
            .map(|(lap, waited, sleeps)| format!("{lap} {waited} {sleeps}\n"))
            .collect();
        std::fs::write(path, text).map_err(|e| lbcs::error::io_failure("write", path, e))
    }

    /// Writes what is left of this agent's track and waits for its writer (`--trace`).
    pub fn finish_trace(&mut self) -> Result<(), Failure> {
        match self.writer.take() {
            Some(writer) => writer.finish(self.filled),
            None => Ok(()),
        }
    }

    pub fn report(&self, name: &str) {
        let mut sorted: Vec<u64> = self.laps().map(|(lap, _, _)| lap).collect();
        if sorted.is_empty() {
            return;
        }
        sorted.sort_unstable();
        let q = |f: f64| sorted[((sorted.len() - 1) as f64 * f) as usize] / 1000;
        let sleeps: u64 = self.laps().map(|(_, _, s)| u64::from(s)).sum();
        tracing::info!(
            "agent `{name}`: {} rounds; round time median {} µs, p99 {} µs, max {} µs; {:.2} wake-ups a round",
            sorted.len(),
            q(0.5),
            q(0.99),
            q(1.0),
            sleeps as f64 / sorted.len() as f64
        );
    }
}

/// A round's spans on its agent's track: `round`, split into `evaluate own`, `wait`,
/// `compute` and `publish` (the phases that took any time).
pub fn spans_of(track: &mut Track, r: &RoundStamps) {
    track.span("round", r.begin, r.end, Some(("round", r.round)));
    let phases = [
        ("evaluate own", r.begin, r.waiting),
        ("wait", r.waiting, r.ready),
        ("compute", r.ready, r.computed),
        ("publish", r.computed, r.end),
    ];
    for (name, from, to) in phases {
        if to > from && (name != "publish" || r.published) {
            track.span(name, from, to, None);
        }
    }
}
