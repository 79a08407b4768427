//! `--trace`: this agent's track of the run's timeline, written while its rounds go by a
//! thread of its own, so that the agent has little left to write when it stops.
//!
//! The agent's thread only stores each round's stamps into slots made before the first
//! round and, every [`BATCH`] rounds, tells the writer how far they are filled (a lock and
//! a wake-up every few thousand rounds, nothing per round). The writer renders the spans of
//! the slots handed over and appends them to the agent's part file. It runs at the lowest
//! priority there is (`SCHED_IDLE`), on every CPU the agent had before it pinned itself:
//! it takes only CPU time no process of the run wants, never a core an agent or the monitor
//! waits for. A killed agent's part then holds its rounds up to about its death; the merge
//! keeps its whole events.

use std::cell::UnsafeCell;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use lbcs::affinity::SavedMask;
use lbcs::error::{Failure, io_failure};
use lbcs::trace::Track;

use crate::round_times::{RoundStamps, spans_of};

/// Rounds handed to the writer at once.
pub const BATCH: usize = 4096;

/// The rounds' stamps: written by the agent's thread in order, each slot once; a slot below
/// the count handed over is only read from then on.
pub struct Slots(Box<[UnsafeCell<RoundStamps>]>);

// SAFETY: a slot is written by one thread before its index is handed over (under the mutex,
// which orders the write before every read) and never again; reads are of handed-over slots.
unsafe impl Sync for Slots {}

impl Slots {
    pub fn new(room: usize) -> Self {
        Slots(
            (0..room)
                .map(|_| UnsafeCell::new(RoundStamps::default()))
                .collect(),
        )
    }

    pub fn room(&self) -> usize {
        self.0.len()
    }

    /// Fills slot `i`. Only the agent's thread writes, each slot once, before handing it over.
    pub fn fill(&self, i: usize, stamps: RoundStamps) {
        // SAFETY: see `Sync`: nobody reads slot i before it is handed over.
        unsafe { *self.0[i].get() = stamps }
    }

    /// The first `n` slots, every one filled.
    pub fn filled(&self, n: usize) -> &[RoundStamps] {
        // SAFETY: UnsafeCell<T> has T's layout; slots below n are written and stay unchanged.
        unsafe { std::slice::from_raw_parts(self.0.as_ptr().cast::<RoundStamps>(), n) }
    }
}

#[derive(Default)]
struct Handed {
    upto: usize,
    done: bool,
}

struct Shared {
    slots: Arc<Slots>,
    handed: Mutex<Handed>,
    wake: Condvar,
}

/// The writer thread of an agent's track.
pub struct TraceWriter {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<(), Failure>>>,
}

impl TraceWriter {
    /// Starts writing the track `name` (placed `order`-th in the timeline) of `slots` into
    /// `path`, on the CPUs of `cpus`.
    pub fn start(
        slots: Arc<Slots>,
        path: PathBuf,
        track: Track,
        cpus: Option<SavedMask>,
    ) -> Result<Self, Failure> {
        let file = File::create(&path).map_err(|e| io_failure("create", &path, e))?;
        let shared = Arc::new(Shared {
            slots,
            handed: Mutex::new(Handed::default()),
            wake: Condvar::new(),
        });
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("trace writer".into())
            .spawn(move || {
                idle(cpus);
                write(&theirs, file, track, &path)
            })
            .map_err(|e| Failure::runtime(format!("cannot start the trace writer: {e}")))?;
        Ok(TraceWriter {
            shared,
            thread: Some(thread),
        })
    }

    /// The first `upto` slots are filled.
    pub fn hand_over(&self, upto: usize) {
        if let Ok(mut h) = self.shared.handed.lock() {
            h.upto = upto;
            self.shared.wake.notify_one();
        }
    }

    /// The first `upto` slots are all there will be: waits until they are written.
    pub fn finish(mut self, upto: usize) -> Result<(), Failure> {
        if let Ok(mut h) = self.shared.handed.lock() {
            h.upto = upto;
            h.done = true;
            self.shared.wake.notify_one();
        }
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(written)) => written,
            Some(Err(_)) => Err(Failure::runtime("the trace writer panicked")),
            None => Ok(()),
        }
    }
}

/// This thread at the lowest priority, on the CPUs the agent had before pinning.
fn idle(cpus: Option<SavedMask>) {
    if let Some(mask) = cpus {
        mask.restore();
    }
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; the parameter is valid for SCHED_IDLE.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_IDLE, &param);
    }
}

/// Renders and appends every batch handed over until the last.
fn write(shared: &Shared, mut file: File, mut track: Track, path: &Path) -> Result<(), Failure> {
    let mut written = 0;
    loop {
        let (upto, done) = {
            let mut h = shared
                .handed
                .lock()
                .map_err(|_| Failure::runtime("the trace writer's lock is poisoned"))?;
            while h.upto == written && !h.done {
                h = shared
                    .wake
                    .wait(h)
                    .map_err(|_| Failure::runtime("the trace writer's lock is poisoned"))?;
            }
            (h.upto, h.done)
        };
        for stamps in &shared.slots.filled(upto)[written..] {
            spans_of(&mut track, stamps);
        }
        file.write_all(track.lines())
            .map_err(|e| io_failure("write", path, e))?;
        track.clear();
        written = upto;
        if done {
            return Ok(());
        }
    }
}
