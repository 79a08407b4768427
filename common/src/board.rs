//! The state board: where the agents of a lockstep run on one host read their peers' states.
//!
//! Over iceoryx2 every agent subscribes to every peer's state service, so a round of K agents
//! is K × (K − 1) receives and each publish delivers to K − 1 subscribers, and a start-up opens
//! K² services. At K = 32 with 8 individuals a swarm that exchange cost five times the model's
//! own work of the round (perf: `Receiver::receive`, the publisher's return of chunks), and the
//! opens made start-up quadratic.
//!
//! So a world that gives its processes a doorbell page (see [`crate::doorbell`]) makes the page
//! larger by a board: per swarm two slots, for its states of the even and of the odd rounds,
//! each a sequence word, the state's label, dopri5 error and publication time, and its
//! positions. An agent publishes its state through iceoryx2 as before (the monitor, the world
//! and every watcher read it there) and writes it on the board as well; its peers read the
//! board and subscribe to nothing. Two slots suffice: an agent publishes its state labelled
//! r + 2 only once it has every peer's state labelled r + 1, and each peer publishes that only
//! once it has read all of round r.
//!
//! A slot is a sequence lock: the writer makes the word odd, writes, then makes it even again;
//! a reader takes what it copied only if the word was even and unchanged around the copy. So
//! a reader never computes with half a state, even one whose writer was killed in the middle
//! (the slot stays odd until the successor writes it again). Nothing on the board decides a
//! bit of the run that the published states would not: a slot holds exactly what its writer
//! published, and the monitor checks what was published.

use std::sync::atomic::{AtomicU64, Ordering, fence};

use crate::error::Failure;
use crate::model::SwarmPositions;
use crate::scenario::{Coupling, Resolved};

/// What a slot says of the state it holds, besides the positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posted {
    /// The state's label.
    pub round: u64,
    /// Its dopri5 error contribution (0 for the fixed-step methods).
    pub error: f64,
    /// When its agent published it (Unix ns): the links delay it from then.
    pub published_unix_ns: u64,
}

/// A slot's words before its positions, on a cache line of their own.
#[repr(C, align(64))]
struct SlotHead {
    /// Odd while the slot is written; 0 before the first write.
    seq: AtomicU64,
    round: AtomicU64,
    error: AtomicU64,
    published_unix_ns: AtomicU64,
}

const HEAD_BYTES: usize = std::mem::size_of::<SlotHead>();
const LINE: usize = 64;
/// How often a read starts again when its writer wrote meanwhile (a copy of the same state
/// sent again), before it reports the state as not there yet.
const READ_TRIES: usize = 4;

/// One swarm's slot: its head, then its xs and ys as words.
struct Slot {
    head: &'static SlotHead,
    xs: &'static [AtomicU64],
    ys: &'static [AtomicU64],
}

/// The board of a run, mapped into this process for its life.
pub struct StateBoard {
    /// Per swarm, the slots of its even and odd rounds.
    slots: Vec<[Slot; 2]>,
}

impl std::fmt::Debug for StateBoard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let counts: Vec<usize> = self.slots.iter().map(|[s, _]| s.xs.len()).collect();
        f.debug_struct("StateBoard")
            .field("counts", &counts)
            .finish()
    }
}

/// The bytes of one slot of a swarm of `n` individuals.
fn slot_bytes(n: usize) -> usize {
    HEAD_BYTES + (2 * n * 8).div_ceil(LINE) * LINE
}

/// The bytes of the board of swarms of `counts` individuals each.
pub fn bytes_for(counts: &[usize]) -> usize {
    counts.iter().map(|&n| 2 * slot_bytes(n)).sum()
}

/// The individuals of each swarm of a run whose agents exchange their states on a board:
/// every lockstep run. A `latest` agent takes every state its links deliver, each after its
/// own delay, which two slots a swarm cannot keep: it reads its subscriptions.
pub fn counts_on_board(r: &Resolved) -> Option<Vec<usize>> {
    match r.scenario.time.coupling {
        Coupling::Lockstep => Some(r.start.iter().map(|p| p.len()).collect()),
        Coupling::Latest => None,
    }
}

impl StateBoard {
    /// The board of swarms of `counts` individuals over `len` bytes at `base`, which must stay
    /// mapped for the process's life, be 64-byte aligned, have been zero when the run began and
    /// be accessed by nothing but boards.
    ///
    /// # Safety
    /// As above: `base .. base + len` is such a shared mapping.
    pub unsafe fn over(base: *mut u8, len: usize, counts: &[usize]) -> Result<Self, Failure> {
        let needed = bytes_for(counts);
        if len < needed || !(base as usize).is_multiple_of(LINE) {
            return Err(Failure::runtime(format!(
                "the run's state board holds {len} bytes where swarms of {counts:?} individuals need {needed}: start every process of a run from the same scenario and build"
            )));
        }
        let mut at = base;
        let mut slot = |n: usize| {
            // SAFETY: the slot lies inside the region (checked above), is 64-byte aligned (the
            // region is, and every slot's size is a multiple of 64), and its bytes are only
            // accessed as these atomics, for which zero is a valid value.
            unsafe {
                let head = &*at.cast::<SlotHead>();
                let words = at.add(HEAD_BYTES).cast::<AtomicU64>();
                let xs = std::slice::from_raw_parts(words, n);
                let ys = std::slice::from_raw_parts(words.add(n), n);
                at = at.add(slot_bytes(n));
                Slot { head, xs, ys }
            }
        };
        let slots = counts.iter().map(|&n| [slot(n), slot(n)]).collect();
        Ok(StateBoard { slots })
    }

    fn slot(&self, k: usize, round: u64) -> &Slot {
        &self.slots[k][(round % 2) as usize]
    }

    /// Writes swarm `k`'s state `posted`, whose individual `i` is at `xy(i)`, into its slot.
    /// Only the swarm's agent writes its slots.
    pub fn post(&self, k: usize, posted: Posted, xy: impl Fn(usize) -> (f64, f64)) {
        let slot = self.slot(k, posted.round);
        let head = slot.head;
        // Odd from here on: a killed writer leaves it odd, and its successor writes it whole.
        let writing = head.seq.load(Ordering::Relaxed) | 1;
        head.seq.store(writing, Ordering::Relaxed);
        fence(Ordering::Release);
        head.round.store(posted.round, Ordering::Relaxed);
        head.error.store(posted.error.to_bits(), Ordering::Relaxed);
        head.published_unix_ns
            .store(posted.published_unix_ns, Ordering::Relaxed);
        for (i, (x, y)) in slot.xs.iter().zip(slot.ys).enumerate() {
            let (px, py) = xy(i);
            x.store(px.to_bits(), Ordering::Relaxed);
            y.store(py.to_bits(), Ordering::Relaxed);
        }
        head.seq.store(writing + 1, Ordering::Release);
    }

    /// Swarm `k`'s state labelled `round`, its positions copied into `into`, once it is on the
    /// board; None before. A later label in its slot means a state was lost, which the
    /// protocol rules out.
    pub fn read(
        &self,
        k: usize,
        round: u64,
        into: &mut SwarmPositions,
    ) -> Result<Option<Posted>, Failure> {
        let slot = self.slot(k, round);
        let head = slot.head;
        for _ in 0..READ_TRIES {
            let before = head.seq.load(Ordering::Acquire);
            if before == 0 || !before.is_multiple_of(2) {
                return Ok(None);
            }
            let posted = Posted {
                round: head.round.load(Ordering::Relaxed),
                error: f64::from_bits(head.error.load(Ordering::Relaxed)),
                published_unix_ns: head.published_unix_ns.load(Ordering::Relaxed),
            };
            if posted.round == round {
                copy_words(slot.xs, &mut into.xs);
                copy_words(slot.ys, &mut into.ys);
            }
            fence(Ordering::Acquire);
            if head.seq.load(Ordering::Relaxed) != before {
                continue;
            }
            return match posted.round {
                r if r == round => Ok(Some(posted)),
                r if r < round => Ok(None),
                r => Err(Failure::runtime(format!(
                    "error: swarm {k} posted state {r} while state {round} was awaited: a state was lost"
                ))),
            };
        }
        Ok(None)
    }
}

fn copy_words(from: &[AtomicU64], into: &mut Vec<f64>) {
    // Sized once, at the first read: the peer's count does not change.
    into.resize(from.len(), 0.0);
    for (to, w) in into.iter_mut().zip(from) {
        *to = f64::from_bits(w.load(Ordering::Relaxed));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::doorbell::{map_shared, memfd};
    use std::os::fd::AsRawFd;
    use std::sync::atomic::AtomicUsize;

    fn board(counts: &[usize]) -> StateBoard {
        let len = bytes_for(counts);
        let fd = memfd(c"lbcs-board-test", len).expect("a memfd");
        let base = map_shared(fd.as_raw_fd(), len).expect("a mapping");
        // SAFETY: a fresh zeroed shared mapping of `len` bytes, kept for the test's process.
        unsafe { StateBoard::over(base, len, counts) }.expect("a board")
    }

    fn posted(round: u64) -> Posted {
        Posted {
            round,
            error: 0.25 * round as f64,
            published_unix_ns: 1_000 + round,
        }
    }

    #[test]
    fn a_state_reads_back_as_posted_under_its_label_only() {
        let b = board(&[3, 5]);
        let mut into = SwarmPositions::zeros(5);
        assert_eq!(b.read(1, 0, &mut into).unwrap(), None, "nothing posted yet");
        b.post(1, posted(0), |i| (i as f64, -(i as f64)));
        assert_eq!(b.read(1, 0, &mut into).unwrap(), Some(posted(0)));
        assert_eq!(into.xs, [0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(into.ys, [0.0, -1.0, -2.0, -3.0, -4.0]);
        assert_eq!(
            b.read(1, 1, &mut into).unwrap(),
            None,
            "the odd slot is empty"
        );
        assert_eq!(
            b.read(0, 0, &mut into).unwrap(),
            None,
            "another swarm's slot"
        );
        // Round 2 is awaited in round 0's slot: not there while it holds round 0.
        assert_eq!(b.read(1, 2, &mut into).unwrap(), None, "round 0 is older");
        b.post(1, posted(1), |_| (7.0, 7.0));
        b.post(1, posted(2), |_| (9.0, 9.0));
        assert_eq!(b.read(1, 1, &mut into).unwrap(), Some(posted(1)));
        assert_eq!(b.read(1, 2, &mut into).unwrap(), Some(posted(2)));
        assert_eq!(into.xs, [9.0; 5]);
    }

    #[test]
    fn a_later_label_than_awaited_is_a_lost_state() {
        let b = board(&[2]);
        let mut into = SwarmPositions::zeros(2);
        b.post(0, posted(6), |_| (1.0, 1.0));
        let e = b
            .read(0, 4, &mut into)
            .expect_err("state 4 was never posted");
        assert!(e.message.contains("a state was lost"), "{}", e.message);
    }

    #[test]
    fn a_slot_left_half_written_reads_as_not_there_until_it_is_written_again() {
        let b = board(&[4]);
        let mut into = SwarmPositions::zeros(4);
        b.post(0, posted(3), |_| (1.0, 2.0));
        // A writer killed in the middle of its write leaves the word odd.
        let head = b.slot(0, 3).head;
        head.seq.fetch_add(1, Ordering::SeqCst);
        assert_eq!(b.read(0, 3, &mut into).unwrap(), None);
        b.post(0, posted(3), |_| (5.0, 6.0));
        assert_eq!(b.read(0, 3, &mut into).unwrap(), Some(posted(3)));
        assert_eq!((into.xs[3], into.ys[3]), (5.0, 6.0));
    }

    #[test]
    fn a_reader_never_sees_half_a_state_while_it_is_rewritten() {
        // One writer posts the same label again and again with the slot's values changing
        // together; every read that succeeds holds one write's values throughout. The writer
        // goes on until the reader has had enough whole reads among its writes (on a loaded
        // machine a fixed number of writes can end before the reader ran at all), or until a
        // deadline, after which the test fails for want of reads.
        const WHOLE_READS: usize = 200;
        let b = board(&[64]);
        let whole = AtomicUsize::new(0);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
        std::thread::scope(|s| {
            let writer = s.spawn(|| {
                let mut v = 0u64;
                while (v < 20_000 || whole.load(Ordering::Relaxed) < WHOLE_READS)
                    && std::time::Instant::now() < deadline
                {
                    v += 1;
                    b.post(0, posted(2), |i| (v as f64, (v + i as u64) as f64));
                }
            });
            let mut into = SwarmPositions::zeros(64);
            while !writer.is_finished() {
                if let Some(p) = b.read(0, 2, &mut into).unwrap() {
                    assert_eq!(p, posted(2));
                    let v = into.xs[0];
                    assert!(into.xs.iter().all(|&x| x == v), "xs of two writes");
                    assert!(into.ys.iter().enumerate().all(|(i, &y)| y == v + i as f64));
                    whole.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
        assert!(
            whole.load(Ordering::Relaxed) >= WHOLE_READS,
            "only {} reads succeeded while the state was rewritten",
            whole.load(Ordering::Relaxed)
        );
    }

    #[test]
    fn a_region_too_small_for_the_scenario_is_refused() {
        let fd = memfd(c"lbcs-board-test", 4096).expect("a memfd");
        let base = map_shared(fd.as_raw_fd(), 4096).expect("a mapping");
        // SAFETY: a fresh zeroed shared mapping of 4096 bytes.
        let e = unsafe { StateBoard::over(base, 4096, &[2048]) }
            .expect_err("2 × 2,048 individuals do not fit in 4 KiB");
        assert!(e.message.contains("same scenario"), "{}", e.message);
    }
}
