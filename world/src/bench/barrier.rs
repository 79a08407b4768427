//! The floor of a lockstep round of K processes on one host: a futex barrier and nothing
//! else. Each process counts itself in; the last of a round starts the next generation and
//! wakes every sleeper with one `FUTEX_WAKE`; the others sleep on the generation word until
//! it moves. No state is exchanged, nothing is supervised: what is left of a round is the
//! wake-ups and the context switches that K processes on this machine's CPUs cannot avoid,
//! which the K-scaling rows hold lbcs's rounds against.

use std::os::fd::OwnedFd;
use std::sync::atomic::{AtomicU32, Ordering::SeqCst};
use std::time::{Duration, Instant};

use lbcs::doorbell::{futex_wait, futex_wake, map_shared, memfd};
use lbcs::error::{CommandResult, Failure, exit};

use super::common::{PeerArgs, time_rounds, write_laps};

/// Where a peer finds the barrier's mapping.
pub const SHM_FD: i32 = 98;
/// The arrival count, then the generation, each on a cache line of its own.
const BYTES: usize = 128;
const STALL: Duration = Duration::from_secs(10);

/// The barrier's mapping (see `doorbell::memfd`).
pub fn create() -> Result<OwnedFd, Failure> {
    memfd(c"lbcs-bench-barrier", BYTES)
}

/// A peer of the barrier (`bench-peer --kind barrier`).
pub fn peer(a: &PeerArgs) -> CommandResult {
    if let Some(cpu) = a.cpu {
        lbcs::affinity::pin_to_cpu(cpu);
    }
    // Kept for the process's life.
    let base = map_shared(SHM_FD, BYTES)?;
    // SAFETY: both words lie inside the mapping, aligned, and only ever accessed atomically.
    let (arrived, generation) = unsafe {
        (
            &*base.cast::<AtomicU32>(),
            &*base.add(64).cast::<AtomicU32>(),
        )
    };
    let swarms = a.swarms as u32;
    let laps = time_rounds(a.rounds, |round| {
        // The generation is read before counting in: the last arrival moves it only after
        // resetting the count, so no arrival of the next round is counted into this one.
        let this = generation.load(SeqCst);
        if arrived.fetch_add(1, SeqCst) + 1 == swarms {
            arrived.store(0, SeqCst);
            generation.store(this.wrapping_add(1), SeqCst);
            futex_wake(generation, i32::MAX);
            return Ok(false);
        }
        let waited = Instant::now();
        while generation.load(SeqCst) == this {
            if waited.elapsed() > STALL {
                return Err(Failure::runtime(format!(
                    "bench: barrier peer {} waited in vain in round {round}",
                    a.index
                )));
            }
            futex_wait(generation, this, Duration::from_secs(1));
        }
        Ok(true)
    })?;
    write_laps(&a.out_file()?, &laps)?;
    Ok(exit::OK)
}
