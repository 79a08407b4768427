//! `inputs.csv`: for every step of every agent, the peer states it computed the step with —
//! their step labels and how old they were — as the agents recorded them. The monitor writes
//! it; `lbcs-world replay` re-executes a run from it.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use super::files::{INPUTS_CSV, INPUTS_HEADER};
use super::log::num;
use crate::error::{Failure, io_failure};
use crate::protocol::PeerInput;

/// One swarm's record of a step: its start time and the peer states it used.
type StepRecord = (f64, Vec<PeerInput>);

/// The file's buffer: K (K − 1) rows a step make it the run directory's largest file.
const OUT_CAPACITY: usize = 1 << 16;

/// The writer of `inputs.csv`: the rows of a step are written, in step order, once every
/// swarm's record of it is in and the step after it is logged — only then is it certain that
/// no successor of a lost agent computes the step again (with a record of its own).
#[derive(Debug)]
pub struct InputsLog {
    out: BufWriter<File>,
    path: std::path::PathBuf,
    names: Vec<String>,
    /// Step → each swarm's record (the latest received: a restarted agent records its step
    /// again, and only its record led to the state that was logged).
    waiting: BTreeMap<u64, Vec<Option<StepRecord>>>,
    /// The next step to write.
    next: u64,
    /// A row as it is put together (reused).
    line: Vec<u8>,
    /// Records and steps already written, emptied, to hold the next ones: K records come in
    /// every step.
    free_records: Vec<Vec<PeerInput>>,
    free_steps: Vec<Vec<Option<StepRecord>>>,
}

impl InputsLog {
    /// A new `inputs.csv` in `dir` for swarms named `names`.
    pub fn create(dir: &Path, names: Vec<String>) -> Result<Self, Failure> {
        let path = dir.join(INPUTS_CSV);
        let file = File::create(&path).map_err(|e| io_failure("create", &path, e))?;
        let mut out = BufWriter::with_capacity(OUT_CAPACITY, file);
        writeln!(out, "{}", INPUTS_HEADER.join(",")).map_err(|e| io_failure("write", &path, e))?;
        Ok(InputsLog {
            out,
            path,
            names,
            waiting: BTreeMap::new(),
            next: 0,
            line: Vec::new(),
            free_records: Vec::new(),
            free_steps: Vec::new(),
        })
    }

    /// Reopens the `inputs.csv` a lost monitor left, keeping the rows of the steps before
    /// `from_step` (whole lines only); the records of `from_step` on are written again.
    pub fn resume(dir: &Path, names: Vec<String>, from_step: u64) -> Result<Self, Failure> {
        let path = dir.join(INPUTS_CSV);
        let keep = match File::open(&path) {
            Ok(f) => kept_bytes(BufReader::new(f), from_step)
                .map_err(|e| io_failure("read", &path, e))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(io_failure("open", &path, e)),
        };
        if keep == 0 {
            let mut log = Self::create(dir, names)?;
            log.next = from_step;
            return Ok(log);
        }
        let file = OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(|e| io_failure("open", &path, e))?;
        file.set_len(keep)
            .map_err(|e| io_failure("truncate", &path, e))?;
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| io_failure("open", &path, e))?;
        Ok(InputsLog {
            out: BufWriter::with_capacity(OUT_CAPACITY, file),
            path,
            names,
            waiting: BTreeMap::new(),
            next: from_step,
            line: Vec::new(),
            free_records: Vec::new(),
            free_steps: Vec::new(),
        })
    }

    /// Takes swarm `swarm`'s record of step `step` (at t); a later record of a step replaces
    /// an earlier one.
    pub fn record(&mut self, step: u64, t: f64, swarm: usize, inputs: &[PeerInput]) {
        if step < self.next || swarm >= self.names.len() {
            return;
        }
        let swarms = self.names.len();
        let free_steps = &mut self.free_steps;
        let row = self
            .waiting
            .entry(step)
            .or_insert_with(|| free_steps.pop().unwrap_or_else(|| vec![None; swarms]));
        let mut record = self.free_records.pop().unwrap_or_default();
        record.clear();
        record.extend_from_slice(inputs);
        row[swarm] = Some((t, record));
    }

    /// Writes the rows of every complete step before `logged`, the latest step logged.
    pub fn write_before(&mut self, logged: u64) -> Result<(), Failure> {
        while let Some(entry) = self.waiting.first_entry() {
            let step = *entry.key();
            if step != self.next || step >= logged || entry.get().iter().any(Option::is_none) {
                break;
            }
            let (step, records) = entry.remove_entry();
            self.write_step(step, records)?;
            self.next = step + 1;
        }
        Ok(())
    }

    /// Writes the rows of one complete step: K (K − 1) a step, the monitor's largest write at
    /// many swarms, each put together in one reused line from bytes, with no formatting
    /// machinery.
    fn write_step(
        &mut self,
        step: u64,
        mut records: Vec<Option<StepRecord>>,
    ) -> Result<(), Failure> {
        let (line, names) = (&mut self.line, &self.names);
        let mut digits = itoa::Buffer::new();
        for (k, (t, inputs)) in records.iter_mut().filter_map(Option::take).enumerate() {
            line.clear();
            line.extend_from_slice(digits.format(step).as_bytes());
            line.push(b',');
            line.extend_from_slice(num(t).as_bytes());
            line.push(b',');
            line.extend_from_slice(names[k].as_bytes());
            line.push(b',');
            let prefix = line.len();
            for p in &inputs {
                line.truncate(prefix);
                let peer = names.get(p.peer as usize).map_or("?", String::as_str);
                line.extend_from_slice(peer.as_bytes());
                line.push(b',');
                line.extend_from_slice(digits.format(p.peer_step).as_bytes());
                line.push(b',');
                push_milliseconds(line, p.age_ns);
                line.push(b'\n');
                self.out
                    .write_all(line)
                    .map_err(|e| io_failure("write", &self.path, e))?;
            }
            self.free_records.push(inputs);
        }
        self.free_steps.push(records);
        Ok(())
    }

    /// Steps whose record is incomplete (a swarm's never came): for the summary's warning.
    pub fn incomplete(&self) -> Vec<u64> {
        self.waiting.keys().copied().collect()
    }

    pub fn flush(&mut self) -> Result<(), Failure> {
        self.out
            .flush()
            .map_err(|e| io_failure("write", &self.path, e))
    }
}

/// Appends nanoseconds as milliseconds, exactly (`1.500000`).
fn push_milliseconds(line: &mut Vec<u8>, ns: u64) {
    line.extend_from_slice(itoa::Buffer::new().format(ns / 1_000_000).as_bytes());
    line.push(b'.');
    let (mut fraction, mut six) = (ns % 1_000_000, [b'0'; 6]);
    for digit in six.iter_mut().rev() {
        *digit = b'0' + (fraction % 10) as u8;
        fraction /= 10;
    }
    line.extend_from_slice(&six);
}

/// Bytes of whole lines of `inputs.csv` (the header and the rows of steps before `from_step`).
fn kept_bytes(reader: impl BufRead, from_step: u64) -> std::io::Result<u64> {
    let mut kept = 0u64;
    for (i, line) in reader.split(b'\n').enumerate() {
        let line = line?;
        let step = std::str::from_utf8(&line)
            .ok()
            .and_then(|l| l.split(',').next())
            .and_then(|s| s.parse::<u64>().ok());
        if i > 0 && step.is_none_or(|s| s >= from_step) {
            break;
        }
        kept += line.len() as u64 + 1;
    }
    Ok(kept)
}

/// One row of `inputs.csv`, with swarms by index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputRow {
    pub step: u64,
    pub swarm: usize,
    pub peer: usize,
    pub peer_step: u64,
}

/// Reads `inputs.csv` of a run whose swarms are `names`: every row, or a message naming the
/// line that is not one.
pub fn read_inputs(path: &Path, names: &[String]) -> Result<Vec<InputRow>, Failure> {
    let text = std::fs::read_to_string(path).map_err(|e| io_failure("read", path, e))?;
    let index = |name: &str, line: usize| {
        names.iter().position(|n| n == name).ok_or_else(|| {
            Failure::bad_input(format!(
                "error: `{}` line {line}: `{name}` names no swarm of the run's scenario.toml\n  fix: replay a run directory as `lbcs-world run` wrote it",
                path.display()
            ))
        })
    };
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || {
            Failure::bad_input(format!(
                "error: `{}` line {}: `{line}` is not a row of {}\n  fix: replay a run directory as `lbcs-world run` wrote it",
                path.display(),
                i + 1,
                INPUTS_HEADER.join(",")
            ))
        };
        if f.len() != INPUTS_HEADER.len() {
            return Err(bad());
        }
        rows.push(InputRow {
            step: f[0].parse().map_err(|_| bad())?,
            swarm: index(f[2], i + 1)?,
            peer: index(f[3], i + 1)?,
            peer_step: f[4].parse().map_err(|_| bad())?,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ages_are_written_as_exact_milliseconds() {
        for ns in [
            0,
            7,
            999_999,
            1_000_000,
            1_500_000,
            12_345_678_901,
            u64::MAX,
        ] {
            let mut line = b"x,".to_vec();
            push_milliseconds(&mut line, ns);
            let expected = format!("x,{}.{:06}", ns / 1_000_000, ns % 1_000_000);
            assert_eq!(String::from_utf8(line).unwrap(), expected);
        }
    }

    fn input(peer: u64, peer_step: u64) -> PeerInput {
        PeerInput {
            peer,
            peer_step,
            age_ns: 1_500_000,
        }
    }

    #[test]
    fn rows_come_out_in_step_order_whatever_the_arrival_and_resume_cuts_them() {
        let dir = std::env::temp_dir().join(format!("lbcs-inputs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let names = vec!["red".to_string(), "blue".to_string()];
        let mut log = InputsLog::create(&dir, names.clone()).unwrap();
        log.record(1, 0.1, 0, &[input(1, 1)]);
        log.record(0, 0.0, 1, &[input(0, 0)]);
        log.record(0, 0.0, 0, &[input(1, 0)]);
        log.write_before(1).unwrap();
        // Swarm 0 records step 1 again (a successor): the later record counts.
        log.record(1, 0.1, 0, &[input(1, 2)]);
        log.record(1, 0.1, 1, &[input(0, 0)]);
        log.write_before(1).unwrap();
        log.flush().unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.join(INPUTS_CSV))
                .unwrap()
                .lines()
                .count(),
            3,
            "step 1 waits for step 2 to be logged"
        );
        log.record(2, 0.2, 0, &[input(1, 2)]);
        log.write_before(3).unwrap();
        log.flush().unwrap();
        assert_eq!(log.incomplete(), vec![2]);
        let text = std::fs::read_to_string(dir.join(INPUTS_CSV)).unwrap();
        assert_eq!(
            text,
            "step,t,swarm,peer,peer_step,age_ms\n0,0.0,red,blue,0,1.500000\n0,0.0,blue,red,0,1.500000\n1,0.1,red,blue,2,1.500000\n1,0.1,blue,red,0,1.500000\n"
        );
        let rows = read_inputs(&dir.join(INPUTS_CSV), &names).unwrap();
        assert_eq!(
            rows[2],
            InputRow {
                step: 1,
                swarm: 0,
                peer: 1,
                peer_step: 2
            }
        );
        drop(log);
        let mut log = InputsLog::resume(&dir, names.clone(), 1).unwrap();
        log.record(1, 0.1, 0, &[input(1, 1)]);
        log.record(1, 0.1, 1, &[input(0, 1)]);
        log.write_before(2).unwrap();
        log.flush().unwrap();
        let text = std::fs::read_to_string(dir.join(INPUTS_CSV)).unwrap();
        assert!(
            text.ends_with(
                "0,0.0,blue,red,0,1.500000\n1,0.1,red,blue,1,1.500000\n1,0.1,blue,red,1,1.500000\n"
            ),
            "{text}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
