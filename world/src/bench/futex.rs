//! The cheapest event-driven exchange there is: the payload rows' protocol over one shared
//! mapping with a futex word per peer. A peer that finds every state it needs already there
//! makes no syscall at all; one that must wait sleeps in `FUTEX_WAIT`, and a publisher calls
//! `FUTEX_WAKE` only for the first publication after someone went to sleep on its word. No transport that sleeps instead of
//! spinning can do a round with fewer kernel crossings, so this bounds what lbcs (or any
//! event-driven middleware) can gain over the socket baseline where the state is small.
//!
//! It is a measuring stick, not a transport: no supervision, no discovery, no interop.

use std::os::fd::OwnedFd;
use std::sync::atomic::{AtomicU32, Ordering::SeqCst};
use std::time::{Duration, Instant};

use lbcs::doorbell::{futex_wait, futex_wake, map_shared, memfd};
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::model::SwarmPositions;

use super::common::{PeerArgs, grid, time_rounds, write_laps};

/// Where a peer finds the shared mapping.
pub const SHM_FD: i32 = 99;
const STALL: Duration = Duration::from_secs(10);

/// One peer's part of the mapping: its label word on a cache line of its own, then its state
/// in two slots. The word holds the last round published plus one, times two, plus
/// [`SLEEPER`] while someone sleeps on it (or is about to) and nothing was published since.
const CONTROL_BYTES: usize = 64;
const SLEEPER: u32 = 1;
const ONE_ROUND: u32 = 2;

fn state_bytes(n: usize) -> usize {
    n * 4 * 8
}

fn part_bytes(n: usize) -> usize {
    // Two slots suffice in lockstep: a peer writes round r + 2 only after every peer
    // published r + 1, which each does only after it has read r.
    (CONTROL_BYTES + 2 * state_bytes(n)).next_multiple_of(4096)
}

/// The peers' shared mapping for `swarms` peers of `n` individuals (see `doorbell::memfd`).
pub fn create(swarms: usize, n: usize) -> Result<OwnedFd, Failure> {
    memfd(c"lbcs-bench-futex", swarms * part_bytes(n))
}

struct Mapping {
    base: *mut u8,
    len: usize,
    n: usize,
}

impl Mapping {
    fn open(fd: i32, swarms: usize, n: usize) -> Result<Self, Failure> {
        let len = swarms * part_bytes(n);
        // Unmapped in Drop.
        let base = map_shared(fd, len)?;
        Ok(Mapping { base, len, n })
    }

    fn part(&self, k: usize) -> *mut u8 {
        // SAFETY: k < swarms, so the part lies inside the mapping.
        unsafe { self.base.add(k * part_bytes(self.n)) }
    }

    fn label(&self, k: usize) -> &AtomicU32 {
        // SAFETY: page-aligned, inside the mapping, and only ever accessed atomically.
        unsafe { &*self.part(k).cast::<AtomicU32>() }
    }

    fn slot(&self, k: usize, round: u64) -> *mut f64 {
        let at = CONTROL_BYTES + (round % 2) as usize * state_bytes(self.n);
        // SAFETY: inside peer k's part; 8-aligned as CONTROL_BYTES and the slots are.
        unsafe { self.part(k).add(at).cast::<f64>() }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: exactly the mapping made in `open`.
        unsafe {
            libc::munmap(self.base.cast(), self.len);
        }
    }
}

/// A peer of the futex exchange (`bench-peer --kind futex`).
pub fn peer(a: &PeerArgs) -> CommandResult {
    if let Some(cpu) = a.cpu {
        lbcs::affinity::pin_to_cpu(cpu);
    }
    let (k, swarms, n) = (a.index, a.swarms, a.individuals);
    let map = Mapping::open(SHM_FD, swarms, n)?;
    let pos = grid(k, n);
    let vel = SwarmPositions::zeros(n);
    let mut theirs: Vec<SwarmPositions> = (0..swarms).map(|_| SwarmPositions::zeros(n)).collect();
    let publish = |round: u64| {
        let slot = map.slot(k, round);
        for i in 0..n {
            // SAFETY: 4n doubles fit the slot; no peer reads this slot before the label says so.
            unsafe {
                slot.add(4 * i).write(pos.xs[i]);
                slot.add(4 * i + 1).write(pos.ys[i]);
                slot.add(4 * i + 2).write(vel.xs[i]);
                slot.add(4 * i + 3).write(vel.ys[i]);
            }
        }
        // One swap publishes the label, clears the sleeper bit and reads it: either a
        // sleeper's arming saw the label, or this swap sees the sleeper and wakes it (its
        // sleep compares the whole word). Only the first publication after a peer went to
        // sleep makes a syscall. No wake-up is lost.
        let before = map.label(k).swap((round as u32 + 1) * ONE_ROUND, SeqCst);
        if before & SLEEPER != 0 {
            futex_wake(map.label(k), i32::MAX);
        }
    };
    // True if it had to sleep.
    let mut wait_for = |round: u64| {
        let due = round as u32 + 1;
        let waited = Instant::now();
        let mut slept = false;
        for l in (0..swarms).filter(|&l| l != k) {
            while map.label(l).load(SeqCst) / ONE_ROUND < due {
                if waited.elapsed() > STALL {
                    return Err(Failure::runtime(format!(
                        "bench: futex peer {k} waited in vain for state {round} of {l}"
                    )));
                }
                let armed = map.label(l).fetch_or(SLEEPER, SeqCst) | SLEEPER;
                if armed / ONE_ROUND < due {
                    slept = true;
                    futex_wait(map.label(l), armed, Duration::from_secs(1));
                }
            }
            let slot = map.slot(l, round);
            let into = &mut theirs[l];
            into.xs.clear();
            into.ys.clear();
            for i in 0..n {
                // SAFETY: the label says peer l finished writing this slot for `round`.
                unsafe {
                    into.xs.push(slot.add(4 * i).read());
                    into.ys.push(slot.add(4 * i + 1).read());
                }
            }
        }
        Ok::<bool, Failure>(slept)
    };
    let laps = time_rounds(a.rounds, |round| {
        publish(round);
        wait_for(round)
    })?;
    std::hint::black_box(&theirs);
    write_laps(&a.out_file()?, &laps)?;
    Ok(exit::OK)
}
