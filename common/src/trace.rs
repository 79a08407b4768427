//! The timeline of a traced run (`lbcs-world run --trace`), in the Chrome trace event format
//! that Perfetto (<https://ui.perfetto.dev>) and `chrome://tracing` read.
//!
//! Each traced process keeps its timestamps in memory while it runs (an agent never formats
//! or writes inside a round) and, when it stops, writes its events as one JSON object a line
//! into a part file of the run directory's [`PARTS_DIR`]. The world merges the parts and its
//! own events into [`TRACE_JSON`] once every child has exited, and removes the parts.
//!
//! Every process of a run on one host reads the same clock, [`now_ns`] (CLOCK_MONOTONIC), so
//! their tracks line up. Each process is one track (its pid, one thread): its spans must nest,
//! and [`Track::span`] is the one place that writes a span, as a complete (`"ph": "X"`) event
//! with integer-nanosecond times written as exact decimal microseconds.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::{Failure, io_failure};

/// The merged timeline in the run directory.
pub const TRACE_JSON: &str = "trace.json";
/// Where the traced processes write their parts while the run goes.
pub const PARTS_DIR: &str = "trace.parts";

/// Nanoseconds on CLOCK_MONOTONIC: the clock every process of one host shares.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Writes nanoseconds as the trace format's microseconds, exactly: `1234567` → `1234.567`.
fn push_micros(out: &mut Vec<u8>, ns: u64) {
    out.extend_from_slice(itoa::Buffer::new().format(ns / 1000).as_bytes());
    let frac = ns % 1000;
    out.extend_from_slice(&[
        b'.',
        b'0' + (frac / 100) as u8,
        b'0' + (frac / 10 % 10) as u8,
        b'0' + (frac % 10) as u8,
    ]);
}

/// One process's track: the events it renders, one JSON object a line, each followed by a
/// comma (the elements of `trace.json`'s array, ready to be copied in). A traced run writes
/// hundreds of thousands of spans at its end, so they are written straight into bytes with
/// `itoa`, not through `format!`.
#[derive(Debug)]
pub struct Track {
    /// `"pid":P,"tid":P`, the same in every event of the track.
    ids: String,
    out: Vec<u8>,
}

impl Track {
    /// The track of this process, named (`agent red`, `monitor`, `world`) and placed `order`-th
    /// in the timeline.
    pub fn new(name: &str, order: u32) -> Self {
        let pid = std::process::id();
        let mut track = Track {
            ids: format!("\"pid\":{pid},\"tid\":{pid}"),
            out: Vec::new(),
        };
        let name = serde_json::to_string(name).unwrap_or_default();
        for (kind, value) in [
            ("process_name", format!("{{\"name\":{name}}}")),
            ("process_sort_index", format!("{{\"sort_index\":{order}}}")),
            ("thread_name", format!("{{\"name\":{name}}}")),
        ] {
            let line = format!(
                "{{\"ph\":\"M\",\"name\":\"{kind}\",{},\"args\":{value}}},\n",
                track.ids
            );
            track.out.extend_from_slice(line.as_bytes());
        }
        track
    }

    /// Room for `bytes` more bytes of events.
    pub fn reserve(&mut self, bytes: usize) {
        self.out.reserve(bytes);
    }

    /// Opens an event of phase `ph` named `name` at `ts_ns`: `{"ph":..,"name":..,pid,tid,"ts":..`.
    fn open_event(&mut self, ph: u8, name: &str, ts_ns: u64) {
        let out = &mut self.out;
        out.extend_from_slice(b"{\"ph\":\"");
        out.push(ph);
        out.extend_from_slice(b"\",\"name\":\"");
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(b"\",");
        out.extend_from_slice(self.ids.as_bytes());
        out.extend_from_slice(b",\"ts\":");
        push_micros(out, ts_ns);
    }

    /// A span from `begin_ns` to `end_ns` (an empty one if `end_ns` is earlier); `arg`, if
    /// any, a name and an integer value (`("round", 3)`). `name` is a plain word.
    pub fn span(&mut self, name: &str, begin_ns: u64, end_ns: u64, arg: Option<(&str, u64)>) {
        self.open_event(b'X', name, begin_ns);
        let out = &mut self.out;
        out.extend_from_slice(b",\"dur\":");
        push_micros(out, end_ns.saturating_sub(begin_ns));
        if let Some((key, value)) = arg {
            out.extend_from_slice(b",\"args\":{\"");
            out.extend_from_slice(key.as_bytes());
            out.extend_from_slice(b"\":");
            out.extend_from_slice(itoa::Buffer::new().format(value).as_bytes());
            out.push(b'}');
        }
        out.extend_from_slice(b"},\n");
    }

    /// A counter's value at `ts_ns` (its own track in Perfetto, under this process).
    pub fn counter(&mut self, name: &str, ts_ns: u64, value: f64) {
        // JSON has no infinities: a counter without a finite value is left out.
        if !value.is_finite() {
            return;
        }
        self.open_event(b'C', name, ts_ns);
        let out = &mut self.out;
        out.extend_from_slice(b",\"args\":{\"");
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(b"\":");
        out.extend_from_slice(ryu::Buffer::new().format_finite(value).as_bytes());
        out.extend_from_slice(b"}},\n");
    }

    /// Writes the track into the parts directory `dir` (see [`part_path`]).
    pub fn write_part(&self, dir: &Path, file_stem: &str) -> Result<PathBuf, Failure> {
        let path = part_path(dir, file_stem);
        std::fs::write(&path, &self.out).map_err(|e| io_failure("write", &path, e))?;
        Ok(path)
    }

    /// The rendered events, one a line, each ending in `,`.
    pub fn lines(&self) -> &[u8] {
        &self.out
    }

    /// Forgets the rendered events (written elsewhere), keeping their room.
    pub fn clear(&mut self) {
        self.out.clear();
    }
}

/// The part file of this process in the parts directory `dir`, named by `file_stem` and the
/// pid (a restarted process writes a part of its own).
pub fn part_path(dir: &Path, file_stem: &str) -> PathBuf {
    dir.join(format!("{file_stem}-{}.jsonl", std::process::id()))
}

impl Track {}

/// Merges the parts in `run_dir/trace.parts` and `extra` (the world's own track) into
/// `run_dir/trace.json`, then removes the parts; returns the size of the file in bytes.
///
/// Each part is copied as it is, by the kernel (`std::io::copy` of one file into another): its
/// events already end in `,` and a new line. A part cut short (its process killed while
/// writing it) is copied up to its last whole event, so the file stays valid JSON.
pub fn merge(run_dir: &Path, extra: &Track) -> Result<u64, Failure> {
    let parts_dir = run_dir.join(PARTS_DIR);
    let mut parts: Vec<PathBuf> = match std::fs::read_dir(&parts_dir) {
        Ok(entries) => entries.flatten().map(|e| e.path()).collect(),
        Err(_) => Vec::new(),
    };
    parts.sort();
    let path = run_dir.join(TRACE_JSON);
    let failed = |e| io_failure("write", &path, e);
    let mut out = File::create(&path).map_err(failed)?;
    out.write_all(b"{\"displayTimeUnit\":\"ns\",\"traceEvents\":[\n")
        .map_err(failed)?;
    for part in &parts {
        copy_whole_events(part, &mut out)?;
    }
    // The world's own track closes the array: its last event without the comma.
    let own = extra.lines();
    out.write_all(own.strip_suffix(EVENT_END).unwrap_or(own))
        .map_err(failed)?;
    out.write_all(b"\n]}\n").map_err(failed)?;
    let _ = std::fs::remove_dir_all(&parts_dir);
    out.metadata().map(|m| m.len()).map_err(failed)
}

/// What ends every event in a track.
const EVENT_END: &[u8] = b",\n";

/// Appends the whole events of the part file `part` to `out`.
fn copy_whole_events(part: &Path, out: &mut File) -> Result<(), Failure> {
    let read_failed = |e| io_failure("read", part, e);
    let mut file = File::open(part).map_err(read_failed)?;
    let len = file.metadata().map_err(read_failed)?.len();
    let mut tail = [0u8; 2];
    let whole = len >= 2
        && file.seek(SeekFrom::End(-2)).is_ok()
        && file.read_exact(&mut tail).is_ok()
        && tail == EVENT_END;
    if whole || len == 0 {
        file.seek(SeekFrom::Start(0)).map_err(read_failed)?;
        std::io::copy(&mut file, out).map_err(|e| io_failure("write", part, e))?;
        return Ok(());
    }
    tracing::warn!(
        "{}: cut short (its process was stopped while writing it); keeping its whole events",
        part.display()
    );
    let bytes = std::fs::read(part).map_err(read_failed)?;
    let end = bytes
        .windows(EVENT_END.len())
        .rposition(|w| w == EVENT_END)
        .map_or(0, |i| i + EVENT_END.len());
    out.write_all(&bytes[..end])
        .map_err(|e| io_failure("write", part, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn microseconds_are_exact_decimals_of_the_nanoseconds() {
        let micros = |ns| {
            let mut out = Vec::new();
            push_micros(&mut out, ns);
            String::from_utf8(out).unwrap()
        };
        assert_eq!(micros(0), "0.000");
        assert_eq!(micros(1_234_567), "1234.567");
        assert_eq!(micros(999), "0.999");
        assert_eq!(micros(u64::MAX), "18446744073709551.615");
    }

    #[test]
    fn a_track_renders_metadata_spans_and_counters_as_json_lines() {
        let mut track = Track::new("agent red", 2);
        track.span("round", 1_000, 3_500, Some(("round", 7)));
        track.span("wait", 1_000, 2_000, None);
        track.counter("L", 2_000, 1.5);
        track.counter("L", 2_500, f64::INFINITY);
        let events: Vec<serde_json::Value> = std::str::from_utf8(track.lines())
            .unwrap()
            .lines()
            .map(|l| l.strip_suffix(',').expect("a comma after every event"))
            .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
            .collect();
        assert_eq!(events.len(), 6, "three metadata, two spans, one counter");
        assert_eq!(events[1]["args"]["sort_index"], 2);
        assert_eq!(events[3]["ph"], "X");
        assert_eq!(events[3]["ts"], 1.0);
        assert_eq!(events[3]["dur"], 2.5);
        assert_eq!(events[3]["args"]["round"], 7);
        assert_eq!(events[4]["ts"], 1.0);
        assert!(
            events[4].get("args").is_none(),
            "a span without an argument has none"
        );
        assert_eq!(events[5]["args"]["L"], 1.5);
    }

    #[test]
    fn merging_gives_one_valid_array_and_keeps_only_whole_events_of_a_part_cut_short() {
        let dir = std::env::temp_dir().join(format!("lbcs-trace-merge-{}", std::process::id()));
        let parts = dir.join(PARTS_DIR);
        std::fs::create_dir_all(&parts).unwrap();
        let mut agent = Track::new("agent red", 2);
        agent.span("round", 0, 10, Some(("round", 0)));
        agent.write_part(&parts, "agent-red").unwrap();
        let mut cut = agent.lines().to_vec();
        cut.extend_from_slice(b"{\"ph\":\"X\",\"na");
        std::fs::write(parts.join("agent-blue-1.jsonl"), cut).unwrap();
        let mut world = Track::new("world", 0);
        world.span("run", 0, 20, None);
        let bytes = merge(&dir, &world).unwrap();
        let text = std::fs::read_to_string(dir.join(TRACE_JSON)).unwrap();
        let parts_left = parts.exists();
        let _ = std::fs::remove_dir_all(&dir);
        let trace: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
        let all = trace["traceEvents"].as_array().unwrap();
        assert_eq!(all.len(), 4 + 4 + 4, "two whole agent parts and the world");
        assert_eq!(bytes, text.len() as u64);
        assert!(!parts_left, "the parts are removed");
    }
}
