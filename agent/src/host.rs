//! The host: one agent process serving one swarm or several.
//!
//! On a host with fewer CPUs than swarms, one process per swarm costs a context switch per
//! swarm per lockstep round, and those switches, not the model, end up being the round (see
//! BENCHMARKS.md). So `lbcs-world run` may give one agent process several swarms
//! (`--swarm a --swarm b …`). Each swarm keeps everything it had as a process of its own —
//! its iceoryx2 node, its ports, its inbox, its rounds — and only the thread is shared: every
//! swarm's life is a future, and wherever a swarm would sleep it yields instead, until its
//! own inbox's doorbell rings or its wait's time is up. When every swarm of the process
//! waits, the process sleeps once, on all their doorbells at once
//! ([`lbcs::doorbell::wait_any`]); that one sleep is what a round costs it.
//!
//! One swarm alone sleeps exactly as a process of its own always has (its doorbell, or the
//! iceoryx2 listener of a run without doorbells): the executor below only polls its future.
//! Several swarms need the run's doorbells, since nothing else lets one sleep wait for any
//! of several inboxes.

use std::cell::{Cell, RefCell};
use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll, Waker};
use std::time::{Duration, Instant};

use iceoryx2::waitset::WaitSetGuard;
use lbcs::doorbell::{self, Doorbell};
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::join::WorldLink;
use lbcs::transport::{Inbox, Svc, Wake};

/// A swarm's life in this process, from its join to its stop.
pub type Life<'a> = Pin<Box<dyn Future<Output = CommandResult> + 'a>>;

/// What the swarms of one process share: the thread, and the sleep when all of them wait.
#[derive(Debug)]
pub struct Host {
    swarms: usize,
    /// The doorbells the waiting swarms sleep on (with the rings each has looked at), and
    /// the earliest time one of their waits is up: gathered during one pass over the swarms.
    waiting: RefCell<Vec<(Doorbell<'static>, u32)>>,
    earliest: Cell<Option<Instant>>,
    /// Whether the last sleep is still to be counted (by the first swarm that wakes from it):
    /// each inbox's count of sleeps then adds up to the process's.
    sleep_uncounted: Cell<bool>,
    /// Swarms that have opened their ports so far (see [`Host::ports_opened`]).
    opened: Cell<usize>,
}

impl Host {
    pub fn new(swarms: usize) -> Self {
        Host {
            swarms,
            waiting: RefCell::new(Vec::with_capacity(swarms)),
            earliest: Cell::new(None),
            sleep_uncounted: Cell::new(false),
            opened: Cell::new(0),
        }
    }

    /// Whether this process serves a single swarm: it then sleeps where that swarm waits.
    fn alone(&self) -> bool {
        self.swarms == 1
    }

    /// Whether several swarms share this process's thread.
    pub fn shares_the_thread(&self) -> bool {
        !self.alone()
    }

    /// Counts a swarm that has opened its ports; true for the last of them (the moment to pin
    /// the process: opening ports is most of a start-up, better done on every CPU).
    pub fn ports_opened(&self) -> bool {
        self.opened.set(self.opened.get() + 1);
        self.opened.get() == self.swarms
    }

    /// Waits on `inbox` as [`WorldLink::wait_until`] does; a swarm sharing the process yields
    /// to the others until its doorbell rings or the wait's time is up, then looks.
    pub async fn wait_until(
        &self,
        world: &mut WorldLink,
        inbox: &Inbox,
        guard: &WaitSetGuard<'_, '_, Svc>,
        until: Option<u64>,
    ) -> Result<Wake, Failure> {
        if self.alone() {
            return world.wait_until(inbox, guard, until);
        }
        let plan = world.plan_wait(until);
        self.until_rung(inbox, Instant::now() + plan.timeout).await;
        let wake = inbox.wait(guard, Duration::ZERO)?;
        world.after_wait(&plan, wake)
    }

    /// [`Host::wait_until`] with no time due: until a ring or the world's liveness period.
    pub async fn wait(
        &self,
        world: &mut WorldLink,
        inbox: &Inbox,
        guard: &WaitSetGuard<'_, '_, Svc>,
    ) -> Result<Wake, Failure> {
        self.wait_until(world, inbox, guard, None).await
    }

    /// Up to `timeout` on `inbox` alone, with no check of the world (a successor's wait for
    /// its hand-over, which checks the world itself).
    pub async fn wait_for(
        &self,
        inbox: &Inbox,
        guard: &WaitSetGuard<'_, '_, Svc>,
        timeout: Duration,
    ) -> Result<Wake, Failure> {
        if self.alone() {
            return inbox.wait(guard, timeout);
        }
        self.until_rung(inbox, Instant::now() + timeout).await;
        inbox.wait(guard, Duration::ZERO)
    }

    /// Pending until `inbox`'s doorbell rang, a termination request came or `deadline` passed.
    async fn until_rung(&self, inbox: &Inbox, deadline: Instant) {
        let mut waited = false;
        std::future::poll_fn(|_| {
            if inbox.rung() || Instant::now() >= deadline {
                if waited && self.sleep_uncounted.replace(false) {
                    inbox.count_sleep();
                }
                return Poll::Ready(());
            }
            waited = true;
            self.wait_for_ring(inbox, deadline);
            Poll::Pending
        })
        .await
    }

    /// Adds `inbox`'s doorbell to the next sleep, which ends by `deadline` at the latest.
    fn wait_for_ring(&self, inbox: &Inbox, deadline: Instant) {
        if let Some(bell) = inbox.doorbell_seen() {
            self.waiting.borrow_mut().push(bell);
        }
        let earliest = self.earliest.get().map_or(deadline, |e| e.min(deadline));
        self.earliest.set(Some(earliest));
    }

    /// Every swarm waits: sleeps until one of their doorbells rings or the earliest of their
    /// waits is up (no sleep at all if either has happened already).
    fn sleep(&self) {
        let mut bells = self.waiting.borrow_mut();
        let left = self.earliest.take().map_or(Duration::ZERO, |e| {
            e.saturating_duration_since(Instant::now())
        });
        if !left.is_zero() && !bells.is_empty() {
            // Counted only if it slept: a swarm later in the pass often rang the others.
            if doorbell::wait_any(&bells, left) != doorbell::Sleep::Already {
                self.sleep_uncounted.set(true);
            }
        }
        // Cleared, not dropped: no allocation from one round to the next.
        bells.clear();
    }

    /// Runs every swarm's life to its end; the process's outcome is the first failure, else
    /// the first exit code other than OK.
    pub fn run(&self, mut lives: Vec<Life<'_>>) -> CommandResult {
        let mut cx = Context::from_waker(Waker::noop());
        let mut outcome = exit::OK;
        while !lives.is_empty() {
            let mut i = 0;
            while i < lives.len() {
                match lives[i].as_mut().poll(&mut cx) {
                    Poll::Pending => i += 1,
                    Poll::Ready(Err(failure)) => return Err(failure),
                    Poll::Ready(Ok(code)) => {
                        if outcome == exit::OK {
                            outcome = code;
                        }
                        // Dropped in place: its ports and node leave the domain now.
                        drop(lives.swap_remove(i));
                    }
                }
            }
            if !lives.is_empty() {
                self.sleep();
            }
        }
        Ok(outcome)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn life<'a>(f: impl Future<Output = CommandResult> + 'a) -> Life<'a> {
        Box::pin(f)
    }

    /// Pending `times` times before it is ready, as a swarm that waits is.
    async fn yields(times: usize) {
        let mut left = times;
        std::future::poll_fn(|_| match left {
            0 => Poll::Ready(()),
            _ => {
                left -= 1;
                Poll::Pending
            }
        })
        .await
    }

    #[test]
    fn every_life_runs_to_its_end_and_the_first_exit_code_other_than_ok_counts() {
        let host = Host::new(3);
        let order = RefCell::new(Vec::new());
        let swarm = |k: usize, waits: usize, code: i32| {
            let order = &order;
            life(async move {
                for _ in 0..waits {
                    order.borrow_mut().push(k);
                    yields(1).await;
                }
                Ok(code)
            })
        };
        let lives = vec![swarm(0, 2, exit::OK), swarm(1, 3, 7), swarm(2, 1, 9)];
        // Swarm 2 ends first (in the second pass), with 9.
        assert_eq!(host.run(lives), Ok(9));
        // Each pass gives every waiting swarm its turn: none runs ahead of the others.
        assert_eq!(*order.borrow(), [0, 1, 2, 0, 1, 1]);
    }

    #[test]
    fn a_failure_ends_the_process_at_once() {
        let host = Host::new(2);
        let lives = vec![
            life(async {
                yields(usize::MAX).await;
                Ok(exit::OK)
            }),
            life(async {
                yields(2).await;
                Err(Failure::runtime("lost"))
            }),
        ];
        assert_eq!(host.run(lives), Err(Failure::runtime("lost")));
    }

    #[test]
    fn the_last_swarm_to_open_its_ports_is_told_so() {
        let host = Host::new(2);
        assert!(!host.ports_opened());
        assert!(host.ports_opened());
        assert!(Host::new(1).ports_opened());
    }
}
