//! Doorbells: the cheap wake-up of the agents' and the monitor's inboxes in a run on one host.
//!
//! An iceoryx2 notification is a datagram on a Unix socket, sent whether or not its listener
//! sleeps, and a wait is an `epoll_wait` plus the drain of the socket. Where a lockstep round
//! is nothing but a wake-up (small states, four agents on two cores) those syscalls are the
//! round: the bench's futex exchange, which makes none unless someone has to sleep, was
//! 2.6–2.8× faster than lbcs over iceoryx2's events at K = 4, and at 8 individuals 1.75×
//! faster than the socket baseline, which lbcs only matched (means, one run).
//!
//! So a world that spawns its processes on one host gives them a doorbell page: one counter
//! per inbox in an anonymous shared mapping (a memfd, so nothing can be left in /dev/shm),
//! inherited at [`INHERITED_FD`] and named by [`ENV`]. Ringing is one atomic step on the
//! counter, plus a `FUTEX_WAKE` only for the first ring after the inbox's owner went to sleep;
//! waiting is a `FUTEX_WAIT` on the counter.
//! The iceoryx2 event services stay: notifications with an event id (announcements, resend
//! requests) still go through them, and the doorbell only says "look". A run spread over
//! hosts, one started with `--no-spawn` or `--no-doorbells`, and every process started by hand
//! use iceoryx2's events alone, as before: whether a run has doorbells is decided once, by its
//! world, for all of its processes.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicU32, Ordering::SeqCst};
use std::time::Duration;

use crate::error::Failure;

/// The environment variable that tells a spawned process where its run's doorbells are.
pub const ENV: &str = "LBCS_DOORBELLS_FD";
/// The descriptor at which a spawned process finds the doorbell page.
pub const INHERITED_FD: i32 = 197;

/// The monitor's inbox, then one per agent.
const SLOTS: usize = 1 + 255;
const SLOT_BYTES: usize = 64;
/// The round barrier's counters follow the doorbells, one per cache line (see [`Arrivals`]),
/// then the word the agents sleep on (see [`Doorbell`]).
const ARRIVAL_SLOTS: usize = 4;
const AGENTS_SLEEP_SLOT: usize = SLOTS + ARRIVAL_SLOTS;
const PAGE_BYTES: usize = (AGENTS_SLEEP_SLOT + 1) * SLOT_BYTES;

/// The most agents a doorbell page serves.
pub const MAX_AGENTS: usize = SLOTS - 1;

/// Whose inbox a doorbell belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bell {
    /// No doorbell: the world's inbox (it also waits for its children's exits), and every
    /// inbox outside a run's lockstep (the bench's floor).
    None,
    Monitor,
    Agent(usize),
}

/// One inbox's doorbell in the page, on a cache line of its own.
#[derive(Debug)]
#[repr(C)]
struct BellCell {
    /// The rings so far times two, plus [`SLEEPING`] while the owner is about to sleep or
    /// sleeps and no ring has come since.
    word: AtomicU32,
    /// Whether a notification with an event id went through the iceoryx2 service as well.
    with_id: AtomicU32,
}

/// One inbox's doorbell: its cell in the page and the futex word its owner sleeps on.
///
/// The monitor sleeps on its own cell's word. The agents all sleep on one word of the page, so
/// that the state which completes a lockstep round wakes every waiting agent with one
/// `FUTEX_WAKE` (see [`Ringing`]) rather than one each: at K = 32 those were 31 syscalls on
/// the round's critical path. An agent woken for another's ring finds its own rings
/// unchanged and sleeps again; in a lockstep every agent that sleeps waits for the same
/// round, so that is rare.
#[derive(Debug, Clone, Copy)]
pub struct Doorbell<'a> {
    cell: &'a BellCell,
    /// None: the owner sleeps on its cell's word.
    shared_sleep: Option<&'a AtomicU32>,
}

/// The bit of a doorbell's word that says its owner sleeps; the rings count above it.
const SLEEPING: u32 = 1;
const ONE_RING: u32 = 2;

/// What a ring leaves to wake: the owner on its own word, or whoever sleeps on a shared one.
enum Wakee<'a> {
    Owner(&'a AtomicU32),
    Sleepers(&'a AtomicU32),
}

impl Wakee<'_> {
    fn wake(self) {
        match self {
            // Only the owner sleeps on its doorbell.
            Wakee::Owner(word) => futex_wake(word, 1),
            Wakee::Sleepers(word) => {
                // A sleeper compares the word with what it read after arming: the change
                // ends a sleep that begins after it.
                word.fetch_add(1, SeqCst);
                futex_wake(word, i32::MAX);
            }
        }
    }
}

impl<'a> Doorbell<'a> {
    /// Rings: the owner looks at everything it waits for (again).
    pub fn ring(&self) {
        if let Some(wakee) = self.ring_quietly() {
            wakee.wake();
        }
    }

    /// Counts a ring; what is left to wake if the owner sleeps.
    fn ring_quietly(&self) -> Option<Wakee<'a>> {
        // One atomic step counts the ring, reads whether the owner sleeps and disarms it: only
        // the first ring after the owner went to sleep makes a syscall. Rings until it sleeps
        // again find it waking already (a second FUTEX_WAKE came once a round in a lockstep
        // of two, while the sleeper's CPU was still waking up). The owner's sleep compares
        // the whole word, so a ring between its arming and its sleep ends the sleep at once.
        let word = &self.cell.word;
        let before = word
            .fetch_update(SeqCst, SeqCst, |w| {
                Some(w.wrapping_add(ONE_RING) & !SLEEPING)
            })
            .unwrap_or_else(|w| w);
        if before & SLEEPING == 0 {
            return None;
        }
        Some(match self.shared_sleep {
            None => Wakee::Owner(word),
            Some(shared) => Wakee::Sleepers(shared),
        })
    }

    /// Says that a notification with an event id is waiting in the iceoryx2 listener, then
    /// rings. Send the notification first.
    pub fn ring_with_id(&self) {
        self.cell.with_id.store(1, SeqCst);
        self.ring();
    }

    pub fn rings(&self) -> u32 {
        self.cell.word.load(SeqCst) / ONE_RING
    }

    /// Whether the owner is armed to sleep (or sleeps) and no ring came since.
    #[cfg(test)]
    fn sleeping(&self) -> bool {
        self.cell.word.load(SeqCst) & SLEEPING != 0
    }

    /// Whether a notification with an event id came since the last call.
    pub fn take_with_id(&self) -> bool {
        // Read first: a swap at every wake-up would take the line from the ringers each time.
        let with_id = &self.cell.with_id;
        with_id.load(SeqCst) != 0 && with_id.swap(0, SeqCst) != 0
    }

    /// Sleeps until the doorbell has rung more than `seen` times (as [`Doorbell::rings`]
    /// counts them), a signal arrives or the timeout passes; on a shared word, also when
    /// another owner's bell woke it (look anyway). Only the owner waits.
    pub fn wait(&self, seen: u32, timeout: Duration) -> Sleep {
        match self.shared_sleep {
            None => {
                if !self.arm(seen) {
                    return Sleep::Already;
                }
                let outcome = futex_wait(&self.cell.word, armed(seen), timeout);
                self.disarm();
                outcome
            }
            Some(shared) => sleep_on_shared(shared, &[(*self, seen)], timeout),
        }
    }

    /// Arms the owner's sleep if no ring came since `seen`: the word then says so to the
    /// next ringer. Whether it armed.
    fn arm(&self, seen: u32) -> bool {
        self.cell
            .word
            .compare_exchange(unrung(seen), armed(seen), SeqCst, SeqCst)
            .is_ok()
    }

    /// Awake: a ringer that finds the bit still set (a timeout, a signal) need not wake.
    fn disarm(&self) {
        self.cell.word.fetch_and(!SLEEPING, SeqCst);
    }
}

/// The word of a doorbell rung `seen` times whose owner is awake.
fn unrung(seen: u32) -> u32 {
    seen.wrapping_mul(ONE_RING) & !SLEEPING
}

/// The word of a doorbell rung `seen` times whose owner is armed to sleep.
fn armed(seen: u32) -> u32 {
    unrung(seen) | SLEEPING
}

/// Sleeps until any of `bells` (each with the rings its owner has seen) rings, a signal
/// arrives or the timeout passes; for a process that serves several agents' inboxes (see
/// the agent's `host`). Every bell must be an agent's: they all sleep on the agents' shared
/// word, which is what lets one sleep wait for any of them. Woken for another process's
/// ring, it returns [`Sleep::Rung`] too: look anyway. [`Sleep::Already`] when a bell had
/// rung before the sleep began (or there is nothing to wait for).
pub fn wait_any(bells: &[(Doorbell<'_>, u32)], timeout: Duration) -> Sleep {
    match bells.first().and_then(|(b, _)| b.shared_sleep) {
        Some(shared) if bells.iter().all(|(b, _)| b.shared_sleep.is_some()) => {
            sleep_on_shared(shared, bells, timeout)
        }
        // One owner's own word, or nothing to wait for.
        _ => match bells {
            [(bell, seen)] => bell.wait(*seen, timeout),
            _ => Sleep::Already,
        },
    }
}

/// Arms every bell, then sleeps on the shared word they ring. A ring after the shared word is
/// read changes it before it wakes, and one before shows in the bells' words read next:
/// neither is slept through.
fn sleep_on_shared(shared: &AtomicU32, bells: &[(Doorbell<'_>, u32)], timeout: Duration) -> Sleep {
    let mut armed_bells = 0;
    for (bell, seen) in bells {
        if !bell.arm(*seen) {
            break;
        }
        armed_bells += 1;
    }
    let outcome = match armed_bells == bells.len() {
        false => Sleep::Already,
        true => {
            let sleepers_seen = shared.load(SeqCst);
            let unrung = bells
                .iter()
                .all(|(bell, seen)| bell.cell.word.load(SeqCst) == armed(*seen));
            match unrung {
                true => futex_wait(shared, sleepers_seen, timeout),
                false => Sleep::Already,
            }
        }
    };
    for (bell, _) in &bells[..armed_bells] {
        bell.disarm();
    }
    outcome
}

/// Rings several doorbells at once (a state that completes a round rings every peer): each
/// owner that sleeps on its own word is woken as its bell rings, and those that sleep on the
/// agents' shared word all with one `FUTEX_WAKE` at [`Ringing::wake`].
#[derive(Debug, Default)]
pub struct Ringing<'a> {
    sleepers: Option<&'a AtomicU32>,
}

impl<'a> Ringing<'a> {
    pub fn ring(&mut self, bell: Doorbell<'a>) {
        match bell.ring_quietly() {
            Some(Wakee::Sleepers(word)) => {
                if let Some(other) = self.sleepers.replace(word)
                    && !std::ptr::eq(other, word)
                {
                    Wakee::Sleepers(other).wake();
                }
            }
            Some(owner) => owner.wake(),
            None => {}
        }
    }

    /// Wakes the sleepers of the shared word, if a bell rung asked for it.
    pub fn wake(self) {
        if let Some(word) = self.sleepers {
            Wakee::Sleepers(word).wake();
        }
    }
}

/// The round barrier of a lockstep on one host: how many agents have published their state
/// of each of the last rounds, so that only the agent whose state completes a round rings
/// the others. Each agent then wakes about once a round, where a ring from every peer woke
/// it up to K − 1 times, to find the round still incomplete K − 2 of them.
///
/// The counters only decide who rings; what an agent computes with is still what its
/// subscribers hold, so a wrong count can cost a wake-up but never change a bit. A count
/// may only err upwards (a state published again counts again): every state published after
/// a round's count has reached K rings as well, so a ring is never lost.
///
/// Counter `r mod 4` counts round r. An agent that publishes its state of round r (computed,
/// not a copy) zeroes the counter of round r + 2, which is that of round r − 2: it has all
/// states of round r − 1, so every agent has published one and thus has all states of round
/// r − 2 and waits for them no more, and no state of round r + 2 can come before this
/// agent's state of round r + 1, published after the zero.
#[derive(Debug)]
pub struct Arrivals<'a> {
    counters: &'a [ArrivalCounter; ARRIVAL_SLOTS],
}

/// One round's counter, on a cache line of its own.
#[derive(Debug)]
#[repr(C, align(64))]
struct ArrivalCounter(AtomicU32);

impl Arrivals<'_> {
    /// Counts in a state of round `round` that this agent computed; whether all `agents`
    /// states of that round are now in, so that the caller rings everyone waiting for them.
    pub fn arrive(&self, round: u64, agents: usize) -> bool {
        self.counter(round + 2).0.store(0, SeqCst);
        self.arrive_again(round, agents)
    }

    /// Counts in a state of round `round` that this agent published before (again on request,
    /// or its predecessor's, handed over): as [`Arrivals::arrive`], but it zeroes nothing,
    /// since a copy may be of an earlier round than those its peers wait for.
    pub fn arrive_again(&self, round: u64, agents: usize) -> bool {
        let counted = self.counter(round).0.fetch_add(1, SeqCst).wrapping_add(1);
        counted as usize >= agents
    }

    fn counter(&self, round: u64) -> &ArrivalCounter {
        &self.counters[(round % ARRIVAL_SLOTS as u64) as usize]
    }
}

/// How a [`Doorbell::wait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sleep {
    /// Rung (or woken for no reason: look anyway).
    Rung,
    /// Rung before the sleep could begin: no sleep at all (what a count of sleeps leaves out).
    Already,
    TimedOut,
    /// A signal arrived.
    Interrupted,
}

/// Sleeps on a futex word of a shared mapping while it holds `seen`, up to `timeout`.
pub fn futex_wait(word: &AtomicU32, seen: u32, timeout: Duration) -> Sleep {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: a shared futex wait on a valid, aligned word of a shared mapping; it returns at
    // once if the word no longer holds `seen`. With a timeout, a signal whose handler runs
    // ends it with EINTR even under SA_RESTART (the kernel's restart block is not taken).
    let rc = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            seen,
            &ts as *const libc::timespec,
        )
    };
    if rc == 0 {
        return Sleep::Rung;
    }
    match std::io::Error::last_os_error().raw_os_error() {
        Some(libc::ETIMEDOUT) => Sleep::TimedOut,
        Some(libc::EINTR) => Sleep::Interrupted,
        // EAGAIN: it rang between the check and the sleep.
        _ => Sleep::Rung,
    }
}

/// Wakes up to `sleepers` processes sleeping on a futex word of a shared mapping.
pub fn futex_wake(word: &AtomicU32, sleepers: i32) {
    // SAFETY: a shared futex wake on a valid, aligned word of a shared mapping.
    unsafe {
        libc::syscall(libc::SYS_futex, word.as_ptr(), libc::FUTEX_WAKE, sleepers);
    }
}

/// A run's doorbell page, mapped into this process, and the run's state board after it (see
/// [`crate::board`]).
#[derive(Debug)]
pub struct Doorbells {
    base: *mut u8,
    /// The page's bytes and the board's.
    len: usize,
    fd: OwnedFd,
}

// SAFETY: the page holds only atomics, shared by design; the mapping lives as long as the
// process (it is never unmapped).
unsafe impl Send for Doorbells {}
unsafe impl Sync for Doorbells {}

impl Doorbells {
    /// A fresh page for a run whose processes this one spawns, followed by `board_bytes` for
    /// its state board (see [`crate::board::bytes_for`]).
    pub fn create(board_bytes: usize) -> Result<Self, Failure> {
        Self::map(memfd(c"lbcs-doorbells", PAGE_BYTES + board_bytes)?)
    }

    /// A fresh page's descriptor alone, with no board, for a process that hands the page on
    /// but rings no bell (the bench for its peers).
    pub fn new_page() -> Result<OwnedFd, Failure> {
        memfd(c"lbcs-doorbells", PAGE_BYTES)
    }

    fn map(fd: OwnedFd) -> Result<Self, Failure> {
        // SAFETY: fstat into a zeroed struct of the right type.
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        if unsafe { libc::fstat(fd.as_raw_fd(), &mut st) } != 0 {
            return Err(os_failure("fstat"));
        }
        if (st.st_size as usize) < PAGE_BYTES {
            return Err(Failure::runtime(format!(
                "the doorbell page at descriptor {} holds {} bytes, not {PAGE_BYTES}: start every process of a run from the same build",
                fd.as_raw_fd(),
                st.st_size
            )));
        }
        // Kept for the process's life.
        let len = st.st_size as usize;
        let base = map_shared(fd.as_raw_fd(), len)?;
        Ok(Doorbells { base, len, fd })
    }

    /// The bytes after the doorbells and the barrier: the run's state board, if its world
    /// made room for one (see [`crate::board::StateBoard::over`]).
    pub fn board_region(&self) -> (*mut u8, usize) {
        // SAFETY: PAGE_BYTES lies within the mapping (checked when it was mapped).
        (unsafe { self.base.add(PAGE_BYTES) }, self.len - PAGE_BYTES)
    }

    /// The descriptor to hand to a spawned process (at [`INHERITED_FD`], with [`ENV`] set).
    pub fn fd(&self) -> i32 {
        self.fd.as_raw_fd()
    }

    /// The page's round barrier (see [`Arrivals`]).
    pub fn arrivals(&self) -> Arrivals<'_> {
        // SAFETY: the counters lie inside the mapping after the doorbells, 64-byte aligned,
        // and their bytes are only ever accessed as these atomics.
        let counters = unsafe {
            &*self
                .base
                .add(SLOTS * SLOT_BYTES)
                .cast::<[ArrivalCounter; ARRIVAL_SLOTS]>()
        };
        Arrivals { counters }
    }

    pub fn get(&self, bell: Bell) -> Option<Doorbell<'_>> {
        let (slot, shared_sleep) = match bell {
            Bell::None => return None,
            Bell::Monitor => (0, None),
            Bell::Agent(k) if 1 + k < SLOTS => (1 + k, Some(self.agents_sleep_word())),
            Bell::Agent(_) => return None,
        };
        // SAFETY: the slot lies inside the mapping, is 64-byte aligned, and its bytes are only
        // ever accessed as these atomics.
        let cell = unsafe { &*self.base.add(slot * SLOT_BYTES).cast::<BellCell>() };
        Some(Doorbell { cell, shared_sleep })
    }

    fn agents_sleep_word(&self) -> &AtomicU32 {
        // SAFETY: the word lies inside the mapping on a cache line of its own, and is only
        // ever accessed as this atomic.
        unsafe {
            &*self
                .base
                .add(AGENTS_SLEEP_SLOT * SLOT_BYTES)
                .cast::<AtomicU32>()
        }
    }
}

/// An anonymous shared memory file of `len` zero bytes (close-on-exec): it has no name in
/// /dev/shm, so nothing is left behind however its processes end.
pub fn memfd(name: &std::ffi::CStr, len: usize) -> Result<OwnedFd, Failure> {
    let failed = |what: &str| {
        Failure::runtime(format!(
            "memfd `{}`: {what}: {}",
            name.to_string_lossy(),
            std::io::Error::last_os_error()
        ))
    };
    // SAFETY: a NUL-terminated name; the descriptor is owned right below.
    let fd = unsafe { libc::memfd_create(name.as_ptr(), libc::MFD_CLOEXEC) };
    if fd < 0 {
        return Err(failed("memfd_create"));
    }
    // SAFETY: `fd` is a fresh descriptor owned by nothing else.
    let fd = unsafe { OwnedFd::from_raw_fd(fd) };
    // SAFETY: a valid memfd; the new length reads as zeros.
    if unsafe { libc::ftruncate(fd.as_raw_fd(), len as libc::off_t) } != 0 {
        return Err(failed("ftruncate"));
    }
    Ok(fd)
}

/// Maps the first `len` bytes of `fd` shared and read-write; the caller unmaps it, or keeps it
/// for the process's life.
pub fn map_shared(fd: i32, len: usize) -> Result<*mut u8, Failure> {
    // SAFETY: a fresh mapping; it aliases nothing of this process.
    let base = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            len,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            fd,
            0,
        )
    };
    if base == libc::MAP_FAILED {
        return Err(os_failure("mmap"));
    }
    Ok(base.cast())
}

fn os_failure(what: &str) -> Failure {
    Failure::runtime(format!(
        "doorbells: {what}: {}",
        std::io::Error::last_os_error()
    ))
}

impl Doorbells {
    /// The page a parent handed to this process at the descriptor [`ENV`] names, if any.
    pub fn inherited() -> Result<Option<Doorbells>, Failure> {
        let Ok(v) = std::env::var(ENV) else {
            return Ok(None);
        };
        let hint = format!(
            "\n  fix: only `lbcs-world run` sets {ENV}; unset it for a process started by hand"
        );
        let fd: i32 = v.trim().parse().map_err(|_| {
            Failure::bad_input(format!(
                "error: environment variable `{ENV}` = `{v}`: no file descriptor{hint}"
            ))
        })?;
        // SAFETY: F_GETFD only asks whether the descriptor is open.
        if unsafe { libc::fcntl(fd, libc::F_GETFD) } < 0 {
            return Err(Failure::bad_input(format!(
                "error: environment variable `{ENV}` = `{v}`: no such open file descriptor{hint}"
            )));
        }
        // SAFETY: the parent placed the page at this open descriptor for this process; from
        // here on this process owns it. (A process that spawns others sets or removes ENV for
        // each child itself.)
        let fd = unsafe { OwnedFd::from_raw_fd(fd) };
        let page = Doorbells::map(fd).map_err(|f| {
            Failure::bad_input(format!(
                "error: environment variable `{ENV}` = `{v}`: {}{hint}",
                f.message
            ))
        })?;
        Ok(Some(page))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn page() -> Doorbells {
        Doorbells::create(0).expect("a doorbell page")
    }

    /// Sleeps on `bell` until it has rung more than `seen` times, again whenever a ring for
    /// another owner woke it; how many sleeps that took. A lost wake-up fails the test.
    fn sleep_until_rung(bell: Doorbell<'_>, seen: u32) -> usize {
        let mut sleeps = 0;
        while bell.rings() == seen {
            let slept = bell.wait(seen, Duration::from_secs(30));
            assert_ne!(slept, Sleep::TimedOut, "a wake-up was lost");
            sleeps += 1;
        }
        sleeps
    }

    /// Returns once the owner of `bell` is armed to sleep (or sleeps).
    fn until_asleep(bell: Doorbell<'_>) {
        while !bell.sleeping() {
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn a_round_is_complete_with_its_last_state_and_counts_stay_apart() {
        let bells = page();
        let arrivals = bells.arrivals();
        // Three agents: the third state of a round completes it, whatever the order.
        assert!(!arrivals.arrive(0, 3));
        assert!(!arrivals.arrive(1, 3), "another round counts apart");
        assert!(!arrivals.arrive(0, 3));
        assert!(arrivals.arrive(0, 3));
        // A state published again after that (on request) rings again: no ring is lost.
        assert!(arrivals.arrive_again(0, 3));
        assert!(!arrivals.arrive(1, 3));
        assert!(arrivals.arrive(1, 3));
        // Round 4 reuses round 0's counter: zeroed by the first state of round 2.
        assert!(!arrivals.arrive(2, 3));
        assert!(!arrivals.arrive(4, 3), "round 4 starts from zero");
        // The counters sit on cache lines of their own, past the last doorbell.
        let at = |r: u64| arrivals.counter(r) as *const ArrivalCounter as usize;
        assert_eq!(at(1) - at(0), SLOT_BYTES);
        let last_bell = bells
            .get(Bell::Agent(MAX_AGENTS - 1))
            .expect("the last agent");
        assert!(at(0) >= last_bell.cell as *const BellCell as usize + SLOT_BYTES);
        let sleep_word = bells.agents_sleep_word() as *const AtomicU32 as usize;
        assert!(
            sleep_word >= at(3) + SLOT_BYTES
                && sleep_word + SLOT_BYTES <= bells.base as usize + PAGE_BYTES
        );
        assert!(at(3) + SLOT_BYTES <= bells.base as usize + PAGE_BYTES);
    }

    #[test]
    fn a_ring_before_the_wait_ends_it_at_once() {
        let bells = page();
        let bell = bells.get(Bell::Agent(3)).expect("agent 3 has a doorbell");
        let seen = bell.rings();
        bell.ring();
        let t = Instant::now();
        assert_eq!(bell.wait(seen, Duration::from_secs(30)), Sleep::Already);
        assert!(t.elapsed() < Duration::from_secs(10));
        assert_eq!(bell.rings(), seen.wrapping_add(1));
    }

    #[test]
    fn an_unrung_wait_times_out() {
        let bells = page();
        let bell = bells
            .get(Bell::Monitor)
            .expect("the monitor has a doorbell");
        let t = Instant::now();
        assert_eq!(
            bell.wait(bell.rings(), Duration::from_millis(30)),
            Sleep::TimedOut
        );
        assert!(t.elapsed() >= Duration::from_millis(30));
        assert!(!bell.sleeping(), "not asleep any more");
    }

    #[test]
    fn a_ring_from_another_thread_wakes_the_sleeper_and_only_its_owner() {
        let bells = page();
        let (bell, other) = (
            bells.get(Bell::Agent(0)).expect("agent 0"),
            bells.get(Bell::Agent(1)).expect("agent 1"),
        );
        let seen = bell.rings();
        let other_seen = other.rings();
        std::thread::scope(|s| {
            s.spawn(|| {
                // Rings only once the owner sleeps, so the wake-up path is the one tested.
                until_asleep(bell);
                bell.ring();
            });
            let t = Instant::now();
            assert_eq!(bell.wait(seen, Duration::from_secs(30)), Sleep::Rung);
            assert!(t.elapsed() < Duration::from_secs(10));
        });
        assert_eq!(
            other.rings(),
            other_seen,
            "another inbox's bell did not ring"
        );
    }

    #[test]
    fn the_ring_that_wakes_the_owner_disarms_it_for_the_rings_after() {
        let bells = page();
        let bell = bells.get(Bell::Agent(5)).expect("agent 5");
        let seen = bell.rings();
        std::thread::scope(|s| {
            s.spawn(|| {
                until_asleep(bell);
                bell.ring();
                // Disarmed by the ring itself, before the owner is even awake: the rings
                // after it find no sleeper and make no syscall.
                assert!(!bell.sleeping());
                bell.ring();
            });
            assert_eq!(bell.wait(seen, Duration::from_secs(30)), Sleep::Rung);
        });
        assert_eq!(bell.rings(), seen.wrapping_add(2));
    }

    #[test]
    fn two_owners_ringing_each_other_in_lockstep_never_lose_a_wake_up() {
        let bells = page();
        let (a, b) = (
            bells.get(Bell::Agent(6)).expect("agent 6"),
            bells.get(Bell::Agent(7)).expect("agent 7"),
        );
        // Each ring is a round; a lost wake-up would show as a wait that times out. The counts
        // start before either thread rings.
        let lockstep = |own: Doorbell<'_>, start: u32, other: Doorbell<'_>| {
            for round in 1..=20_000u32 {
                other.ring();
                let mut seen = own.rings();
                while seen.wrapping_sub(start) < round {
                    let slept = own.wait(seen, Duration::from_secs(5));
                    assert_ne!(slept, Sleep::TimedOut, "round {round}: a wake-up was lost");
                    seen = own.rings();
                }
            }
        };
        let (start_a, start_b) = (a.rings(), b.rings());
        std::thread::scope(|s| {
            s.spawn(|| lockstep(a, start_a, b));
            s.spawn(|| lockstep(b, start_b, a));
        });
    }

    #[test]
    fn ringing_several_agents_wakes_every_sleeper_with_one_wake() {
        let bells = page();
        let agents: Vec<Doorbell<'_>> = (10..14)
            .map(|k| bells.get(Bell::Agent(k)).expect("an agent"))
            .collect();
        let seen: Vec<u32> = agents.iter().map(|b| b.rings()).collect();
        let before = bells.agents_sleep_word().load(SeqCst);
        std::thread::scope(|s| {
            for (bell, &seen) in agents.iter().zip(&seen) {
                // Woken for another's ring, it sleeps again until its own comes.
                s.spawn(move || sleep_until_rung(*bell, seen));
            }
            for &bell in &agents {
                until_asleep(bell);
            }
            let mut ringing = Ringing::default();
            for &bell in &agents {
                ringing.ring(bell);
            }
            ringing.wake();
        });
        // All four slept on the agents' word, and one wake ended every sleep.
        assert_eq!(
            bells.agents_sleep_word().load(SeqCst),
            before.wrapping_add(1)
        );
        for (bell, seen) in agents.iter().zip(seen) {
            assert_eq!(bell.rings(), seen.wrapping_add(1));
        }
    }

    #[test]
    fn an_agent_woken_for_another_agents_ring_finds_no_ring_of_its_own() {
        let bells = page();
        let (mine, other) = (
            bells.get(Bell::Agent(20)).expect("agent 20"),
            bells.get(Bell::Agent(21)).expect("agent 21"),
        );
        let (seen, other_seen) = (mine.rings(), other.rings());
        std::thread::scope(|s| {
            s.spawn(|| {
                until_asleep(mine);
                until_asleep(other);
                other.ring();
                // The other is awake and disarmed; this one was woken too and sleeps again.
                while other.sleeping() || !mine.sleeping() {
                    std::thread::sleep(Duration::from_millis(1));
                }
                mine.ring();
            });
            s.spawn(|| {
                let _ = other.wait(other_seen, Duration::from_secs(30));
            });
            assert!(sleep_until_rung(mine, seen) >= 1);
        });
        assert_eq!(other.rings(), other_seen.wrapping_add(1));
    }

    #[test]
    fn one_sleep_on_several_bells_ends_with_a_ring_of_any_of_them() {
        let bells = page();
        let hosted: Vec<Doorbell<'_>> = (30..33)
            .map(|k| bells.get(Bell::Agent(k)).expect("an agent"))
            .collect();
        for ringer in 0..hosted.len() {
            let seen: Vec<(Doorbell<'_>, u32)> = hosted.iter().map(|&b| (b, b.rings())).collect();
            std::thread::scope(|s| {
                s.spawn(|| {
                    for &bell in &hosted {
                        until_asleep(bell);
                    }
                    hosted[ringer].ring();
                });
                let t = Instant::now();
                assert_eq!(wait_any(&seen, Duration::from_secs(30)), Sleep::Rung);
                assert!(t.elapsed() < Duration::from_secs(10), "a wake-up was lost");
            });
            // Awake, every bell is disarmed: the next ring to any of them makes no syscall.
            assert!(hosted.iter().all(|b| !b.sleeping()));
            assert_eq!(hosted[ringer].rings(), seen[ringer].1.wrapping_add(1));
        }
    }

    #[test]
    fn a_sleep_on_several_bells_does_not_begin_after_one_rang_and_leaves_none_armed() {
        let bells = page();
        let (a, b) = (
            bells.get(Bell::Agent(40)).expect("agent 40"),
            bells.get(Bell::Agent(41)).expect("agent 41"),
        );
        let seen = [(a, a.rings()), (b, b.rings())];
        b.ring();
        let t = Instant::now();
        assert_eq!(wait_any(&seen, Duration::from_secs(30)), Sleep::Already);
        assert!(t.elapsed() < Duration::from_secs(10));
        assert!(!a.sleeping() && !b.sleeping(), "nothing left armed");
        // Unrung, it times out like one bell's wait.
        let seen = [(a, a.rings()), (b, b.rings())];
        assert_eq!(wait_any(&seen, Duration::from_millis(20)), Sleep::TimedOut);
        assert!(!a.sleeping() && !b.sleeping());
    }

    #[test]
    fn a_ring_with_an_id_is_told_once() {
        let bells = page();
        let bell = bells.get(Bell::Agent(2)).expect("agent 2");
        assert!(!bell.take_with_id());
        bell.ring_with_id();
        assert!(bell.take_with_id());
        assert!(!bell.take_with_id());
    }

    #[test]
    fn a_handled_signal_ends_the_sleep_even_with_sa_restart() {
        extern "C" fn ignore(_: libc::c_int) {}
        // SAFETY: installs a handler that does nothing, for a signal nothing else here uses.
        unsafe {
            let mut act: libc::sigaction = std::mem::zeroed();
            act.sa_sigaction = ignore as extern "C" fn(libc::c_int) as usize;
            act.sa_flags = libc::SA_RESTART;
            libc::sigaction(libc::SIGUSR2, &act, std::ptr::null_mut());
        }
        let bells = page();
        let bell = bells.get(Bell::Agent(4)).expect("agent 4");
        // SAFETY: pthread_self has no preconditions.
        let sleeper = unsafe { libc::pthread_self() };
        let done = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| {
                // Again and again: a signal just before the sleeper enters the kernel is
                // handled without ending anything.
                while !done.load(SeqCst) {
                    if bell.sleeping() {
                        // SAFETY: the sleeping thread exists until this scope ends.
                        unsafe { libc::pthread_kill(sleeper, libc::SIGUSR2) };
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            });
            let slept = bell.wait(bell.rings(), Duration::from_secs(30));
            done.store(true, SeqCst);
            assert_eq!(slept, Sleep::Interrupted);
        });
    }

    #[test]
    fn every_inbox_has_its_own_line_and_the_world_none() {
        let bells = page();
        assert!(bells.get(Bell::None).is_none());
        assert!(
            bells.get(Bell::Agent(SLOTS - 1)).is_none(),
            "beyond the page"
        );
        let at = |b: Bell| bells.get(b).map(|d| d.cell as *const BellCell as usize);
        let monitor = at(Bell::Monitor).expect("monitor");
        let agent0 = at(Bell::Agent(0)).expect("agent 0");
        let last = at(Bell::Agent(SLOTS - 2)).expect("the last agent");
        assert_eq!(agent0 - monitor, SLOT_BYTES);
        assert_eq!(monitor % SLOT_BYTES, 0);
        assert!(last + std::mem::size_of::<BellCell>() <= monitor + PAGE_BYTES);
    }
}
