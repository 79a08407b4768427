//! The monitor's large checks shared among the CPUs: [`Split`] runs a function over
//! contiguous parts of `0..n` on a few threads and hands the results back in order.
//!
//! Why: on a machine with as many CPUs as agent processes, a lockstep round is as slow as its
//! slowest agent, and a check that holds one CPU for milliseconds stalls the agent there
//! while the other waits for it. At 2 × 2,048 individuals the monitor's full re-evaluation
//! every `verify_every` steps and its collision-set search every step came to about a sixth
//! of an agent's step, all on one agent's path; split over both CPUs, each agent loses half
//! as much. Each part is the same function of the same positions whatever thread computes
//! it, and the parts are put together in order, so the bits are those of one thread.
//!
//! A thread's start costs some tens of µs, so there is at most one part per [`MIN_PART`]
//! individuals: small configurations stay on one thread.

use std::ops::Range;

/// How many threads a check may use; one by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Split {
    threads: usize,
}

impl Default for Split {
    fn default() -> Self {
        Split::NONE
    }
}

/// The individuals of work per part (the swarms' individuals of an evaluation, the points
/// that search a tree): the collision-set search takes about 0.4 µs an individual (1.8 ms a
/// step at 4,096), so a part of 512 is about 200 µs of work, several times a thread's start.
pub const MIN_PART: usize = 512;

impl Split {
    /// One thread: what every process but the monitor uses.
    pub const NONE: Split = Split { threads: 1 };

    /// Every CPU this process may use.
    pub fn across_cpus() -> Split {
        let cpus = std::thread::available_parallelism().map_or(1, usize::from);
        Split { threads: cpus }
    }

    /// Exactly `threads` threads where the work allows: for the tests of what splits.
    #[cfg(test)]
    pub(crate) fn of(threads: usize) -> Split {
        Split { threads }
    }

    /// `f` of contiguous parts of `0..n`, each of about the same total `weight` (in
    /// individuals), at most one per [`MIN_PART`] of it, in order: the first part on this
    /// thread, the others on threads of their own.
    pub fn map<T: Send>(
        self,
        n: usize,
        weight: impl Fn(usize) -> usize,
        f: impl Fn(Range<usize>) -> T + Sync,
    ) -> Vec<T> {
        let parts = parts(n, self.threads, weight);
        if parts.len() <= 1 {
            return parts.into_iter().map(f).collect();
        }
        std::thread::scope(|scope| {
            let f = &f;
            let others: Vec<_> = parts[1..]
                .iter()
                .map(|part| {
                    let part = part.clone();
                    scope.spawn(move || f(part))
                })
                .collect();
            let mut out = vec![f(parts[0].clone())];
            for other in others {
                match other.join() {
                    Ok(done) => out.push(done),
                    Err(panic) => std::panic::resume_unwind(panic),
                }
            }
            out
        })
    }
}

/// At most `threads` contiguous, non-empty parts of `0..n`, and at most one per [`MIN_PART`]
/// of the total `weight`, cut where the running total passes each share.
fn parts(n: usize, threads: usize, weight: impl Fn(usize) -> usize) -> Vec<Range<usize>> {
    let total: usize = (0..n).map(&weight).sum();
    let threads = threads.min(total / MIN_PART).clamp(1, n.max(1));
    let mut parts = Vec::with_capacity(threads);
    let (mut start, mut sum) = (0, 0);
    for i in 0..n {
        sum += weight(i);
        let share = total * (parts.len() + 1) / threads;
        if sum >= share && parts.len() + 1 < threads {
            parts.push(start..i + 1);
            start = i + 1;
        }
    }
    if start < n || parts.is_empty() {
        parts.push(start..n);
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_cover_everything_once_in_order_and_balance_the_weight() {
        assert_eq!(parts(2, 2, |_| 2048), [0..1, 1..2]);
        assert_eq!(parts(4096, 2, |_| 1), [0..2048, 2048..4096]);
        assert_eq!(parts(5, 2, |_| 1000), [0..3, 3..5]);
        assert_eq!(parts(3, 2, |i| [10_000, 1000, 1000][i]), [0..1, 1..3]);
        assert_eq!(parts(1, 4, |_| 5000), vec![0..1]);
        assert_eq!(parts(3, 1, |_| 5000), vec![0..3]);
        assert_eq!(parts(0, 2, |_| 1), vec![0..0]);
        for n in 1..40 {
            for threads in 1..6 {
                let p = parts(n, threads, |i| 300 * (i % 3 + 1));
                assert!(p.len() <= threads && !p.is_empty());
                assert_eq!(p[0].start, 0);
                assert_eq!(p.last().unwrap().end, n);
                assert!(p.windows(2).all(|w| w[0].end == w[1].start));
                assert!(p.iter().all(|r| !r.is_empty()));
            }
        }
    }

    #[test]
    fn small_work_stays_on_one_thread() {
        // 16 swarms of 8: the many-swarms ring.
        assert_eq!(parts(16, 2, |_| 8), vec![0..16]);
        assert_eq!(parts(1023, 2, |_| 1), vec![0..1023]);
        assert_eq!(parts(1024, 2, |_| 1).len(), 2);
    }

    #[test]
    fn a_split_map_gives_what_one_thread_gives_in_the_same_order() {
        let square = |r: Range<usize>| r.map(|i| i * i).collect::<Vec<_>>();
        let one: Vec<usize> = Split::NONE.map(4000, |_| 1, square).concat();
        let four: Vec<usize> = Split { threads: 4 }.map(4000, |_| 1, square).concat();
        assert_eq!(one, four);
        assert_eq!(one.len(), 4000);
    }
}
