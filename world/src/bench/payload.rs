//! (c) Round latency against payload size: the lockstep exchange of K = 2 swarm processes,
//! once over lbcs's own shared-memory services (`lbcs::ipc`: the state services, inboxes and
//! `receive_label` the agents use, no model work) and once as a copy-based baseline of the
//! same protocol: all-to-all Unix-domain sockets carrying each state serialised to bytes.
//!
//! Round r in both: publish the own state labelled r, wake the peers, wait until every peer's
//! state r is in, copy it out. A lap is the time between two successive publications.

use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, IntoRawFd};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use lbcs::error::{CommandResult, Context, Failure, exit};
use lbcs::model::SwarmPositions;
use lbcs::protocol::{Individual, LAYOUT_HASH, StateHeader};
use lbcs::transport::{self, Domain, Participant, StateQos, Wake, Wakeups};

use super::common::{PeerArgs, Spawned, cores, grid, time_rounds, write_laps};
use super::stats::{LapSplit, Latency, Recorder, SplitRecorder, read_laps};

/// Window of the state services' QoS, as in a default run.
const WINDOW: usize = 16;
const STALL: Duration = Duration::from_secs(10);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Lbcs,
    Uds,
    /// The bound: a futex word per peer in one shared mapping (see `super::futex`).
    Futex,
    /// No state at all, only a futex barrier (see `super::barrier`): the floor of a round
    /// of many processes.
    Barrier,
}

impl Transport {
    pub fn kind(self) -> &'static str {
        match self {
            Transport::Lbcs => "lbcs",
            Transport::Uds => "uds",
            Transport::Futex => "futex",
            Transport::Barrier => "barrier",
        }
    }
}

/// Where the peers run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerCpus {
    /// Peer k on CPU k mod cores, as `run --pin` places agents: a peer that waits sleeps on
    /// its own CPU, and the state that ends its wait comes with a wake-up from another.
    OnePerPeer,
    /// Every peer on the first CPU, as the default placement packs a small run's agents: a
    /// peer that waits yields the CPU to the one whose state it waits for, and no other CPU
    /// is woken. What is left of a round is the transports' own work.
    Shared,
    /// Unpinned, as `run --placement scheduler` leaves the agents.
    Scheduler,
}

impl PeerCpus {
    fn cpu(self, k: usize) -> Option<usize> {
        match self {
            PeerCpus::OnePerPeer => Some(k % cores()),
            PeerCpus::Shared => Some(0),
            PeerCpus::Scheduler => None,
        }
    }
}

/// Runs `swarms` peers exchanging `n` individuals each for `rounds` rounds; returns the laps
/// of all peers after warm-up, and how they split between rounds with and without a sleep.
pub fn measure(
    transport: Transport,
    run_id: &str,
    swarms: usize,
    n: usize,
    rounds: usize,
    cpus: PeerCpus,
    scratch: &Path,
) -> Result<(Latency, LapSplit), Failure> {
    let mut peers = Vec::new();
    // The baseline's sockets: one connected pair per two peers, made here and inherited.
    let mut pairs: Vec<Vec<(usize, UnixStream)>> = (0..swarms).map(|_| Vec::new()).collect();
    if transport == Transport::Uds {
        for a in 0..swarms {
            for b in a + 1..swarms {
                let (sa, sb) = UnixStream::pair()
                    .map_err(|e| Failure::runtime(format!("bench: socketpair: {e}")))?;
                pairs[a].push((b, sa));
                pairs[b].push((a, sb));
            }
        }
    }
    // Shared by the peers: the futex exchange's mapping, lbcs's doorbells (as a world gives
    // its agents).
    let shared = match transport {
        Transport::Futex => Some((super::futex::create(swarms, n)?, super::futex::SHM_FD)),
        Transport::Barrier => Some((super::barrier::create()?, super::barrier::SHM_FD)),
        Transport::Lbcs => Some((
            lbcs::doorbell::Doorbells::new_page()?,
            lbcs::doorbell::INHERITED_FD,
        )),
        Transport::Uds => None,
    };
    let files: Vec<_> = (0..swarms)
        .map(|k| scratch.join(format!("{}-{n}-{k}.laps", transport.kind())))
        .collect();
    for k in 0..swarms {
        let mut args = vec![
            "--kind".to_string(),
            transport.kind().into(),
            "--run-id".into(),
            run_id.into(),
            "--index".into(),
            k.to_string(),
            "--swarms".into(),
            swarms.to_string(),
            "--individuals".into(),
            n.to_string(),
            "--rounds".into(),
            rounds.to_string(),
            "--out".into(),
            files[k].display().to_string(),
        ];
        if let Some(cpu) = cpus.cpu(k) {
            args.extend(["--cpu".into(), cpu.to_string()]);
        }
        let mut inherit = Vec::new();
        for (l, s) in std::mem::take(&mut pairs[k]) {
            // Each peer finds its socket to peer l at fd 100 + l.
            let target = 100 + l as i32;
            args.extend(["--fd".into(), format!("{l}:{target}")]);
            inherit.push((s.into_raw_fd(), target));
        }
        let spawned = match &shared {
            Some((fd, at)) => Spawned::peer_with_fds(&args, &[(fd.as_raw_fd(), *at)]),
            None => Spawned::peer_with_fds(&args, &inherit),
        };
        for (fd, _) in inherit {
            // SAFETY: `fd` came from `into_raw_fd` above and is closed exactly once here.
            drop(unsafe { std::os::fd::OwnedFd::from_raw_fd(fd) });
        }
        peers.push(spawned?);
    }
    for p in &mut peers {
        p.wait_ok()?;
    }
    let mut rec = Recorder::new();
    let mut split = SplitRecorder::new();
    for f in &files {
        let laps = read_laps(f).map_err(Failure::runtime)?;
        let _ = std::fs::remove_file(f);
        for lap in &laps {
            rec.record(lap.ns);
        }
        split.record(&laps);
    }
    let none = || Failure::runtime("bench: no payload samples");
    Ok((
        rec.summary().ok_or_else(none)?,
        split.summary().ok_or_else(none)?,
    ))
}

fn interrupted() -> Failure {
    Failure {
        code: exit::INTERRUPTED,
        message: "interrupted".into(),
    }
}

/// A peer over lbcs's shared memory, set up exactly like an agent.
pub fn lbcs_peer(a: &PeerArgs) -> CommandResult {
    if let Some(cpu) = a.cpu {
        lbcs::affinity::pin_to_cpu(cpu);
    }
    let k = a.index;
    // The doorbell page the bench handed down, as the world hands it to an agent.
    let domain = Domain::new(&a.run_id, None)?.with_wakeups(Wakeups::inherited()?);
    let node = Participant::new(&domain, &format!("lbcs-bench-peer-{k}"))?;
    let own_events = node.event_service(&transport::names::agent_events(k))?;
    let inbox = node.inbox(&own_events, transport::Bell::Agent(k))?;
    let guard = inbox.attach()?;
    let mut exchange = LbcsExchange::open(&node, a, &inbox, &guard)?;
    exchange.await_connected()?;
    let laps = time_rounds(a.rounds, |round| {
        let sleeps = inbox.sleeps();
        exchange.publish(round)?;
        exchange.wait_for(round, false)?;
        Ok(inbox.sleeps() != sleeps)
    })?;
    write_laps(&a.out_file()?, &laps)?;
    // One more label says "I have every state I need": a peer leaves only when all others
    // said so (or already left), so no one's last state vanishes with its publisher unread.
    let done = a.rounds as u64 + 1;
    exchange.publish(done)?;
    exchange.wait_for(done, true)?;
    Ok(exit::OK)
}

/// Another lbcs peer as this one follows it: its state service, subscription and inbox.
struct LbcsPeer {
    index: usize,
    svc: transport::StateService,
    sub: transport::StateSubscriber,
    notifier: transport::Notifier,
    _events: transport::EventService,
}

/// One lbcs peer's side of the exchange: its own state, what it received, and the ports.
struct LbcsExchange<'g, 'i> {
    k: usize,
    n: usize,
    swarms: usize,
    inbox: &'i transport::Inbox,
    guard: &'g WaitSetGuard<'i, 'i, transport::Svc>,
    peers: Vec<LbcsPeer>,
    own: transport::StateService,
    publisher: iceoryx2::port::publisher::Publisher<transport::Svc, [Individual], StateHeader>,
    pos: SwarmPositions,
    vel: SwarmPositions,
    theirs: Vec<SwarmPositions>,
    /// Reused every round, as the agent's: no allocation on the per-round path.
    have: Vec<bool>,
}

impl<'g, 'i> LbcsExchange<'g, 'i> {
    fn open(
        node: &Participant,
        a: &PeerArgs,
        inbox: &'i transport::Inbox,
        guard: &'g WaitSetGuard<'i, 'i, transport::Svc>,
    ) -> Result<Self, Failure> {
        let (k, swarms, n) = (a.index, a.swarms, a.individuals);
        // Sized like the state services of an rk4 run.
        let qos = StateQos {
            swarms,
            window: WINDOW,
            rounds_per_step: 4,
        };
        let mut peers = Vec::new();
        for l in (0..swarms).filter(|&l| l != k) {
            let (svc, sub) = node.subscribe_to_peer(l, qos)?;
            let events = node.event_service(&transport::names::agent_events(l))?;
            let notifier = node.notifier(&events, transport::Bell::Agent(l))?;
            peers.push(LbcsPeer {
                index: l,
                svc,
                sub,
                notifier,
                _events: events,
            });
        }
        let own = node.state_service(k, qos)?;
        let publisher = own
            .publisher_builder()
            .initial_max_slice_len(n)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .or_runtime("bench: publisher")?;
        Ok(LbcsExchange {
            k,
            n,
            swarms,
            inbox,
            guard,
            have: vec![false; peers.len()],
            peers,
            own,
            publisher,
            pos: grid(k, n),
            vel: SwarmPositions::zeros(n),
            theirs: (0..swarms).map(|_| SwarmPositions::zeros(n)).collect(),
        })
    }

    fn wake_all(&self) {
        transport::Notifier::notify_all(self.peers.iter().map(|p| &p.notifier));
    }

    /// Everyone subscribed to everyone before the first state: none is missed.
    fn await_connected(&self) -> Result<(), Failure> {
        self.wake_all();
        let deadline = Instant::now() + STALL;
        while !(self.own.dynamic_config().number_of_subscribers() == self.swarms - 1
            && self
                .peers
                .iter()
                .all(|p| p.svc.dynamic_config().number_of_publishers() == 1))
        {
            if Instant::now() >= deadline {
                return Err(Failure::runtime("bench: the lbcs peers did not connect"));
            }
            if self.inbox.wait(self.guard, Duration::from_millis(100))? == Wake::Terminate {
                return Err(interrupted());
            }
        }
        Ok(())
    }

    fn publish(&self, round: u64) -> Result<(), Failure> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(self.n)
            .or_runtime("bench: loan")?;
        *sample.user_header_mut() = StateHeader {
            layout_hash: LAYOUT_HASH,
            round,
            swarm: self.k as u32,
            count: self.n as u32,
            ..StateHeader::default()
        };
        transport::write_state(sample, &self.pos, &self.vel)?
            .send()
            .or_runtime("bench: send")?;
        self.wake_all();
        Ok(())
    }

    /// Waits for every peer's state `round`; with `or_gone`, a peer whose publisher is gone
    /// counts as arrived too.
    fn wait_for(&mut self, round: u64, or_gone: bool) -> Result<(), Failure> {
        self.have.fill(false);
        let waited = Instant::now();
        loop {
            for (p, got) in self.peers.iter().zip(self.have.iter_mut()) {
                if !*got {
                    *got = transport::receive_label(
                        &p.sub,
                        p.index,
                        round,
                        Some(&mut self.theirs[p.index]),
                    )?
                    .is_some()
                        || (or_gone && p.svc.dynamic_config().number_of_publishers() == 0);
                }
            }
            if self.have.iter().all(|&h| h) {
                return Ok(());
            }
            match self.inbox.wait(self.guard, Duration::from_secs(1))? {
                Wake::Terminate => return Err(interrupted()),
                _ if waited.elapsed() > STALL => {
                    return Err(Failure::runtime(format!(
                        "bench: peer {} waited in vain for state {round}",
                        self.k
                    )));
                }
                _ => {}
            }
        }
    }
}

/// A peer of the copy-based baseline: the same rounds over Unix-domain sockets, each state
/// serialised to little-endian bytes and parsed back on arrival.
pub fn uds_peer(a: &PeerArgs) -> CommandResult {
    if let Some(cpu) = a.cpu {
        lbcs::affinity::pin_to_cpu(cpu);
    }
    let (k, n) = (a.index, a.individuals);
    let mut socks: Vec<(usize, UnixStream)> = Vec::new();
    for spec in &a.fds {
        // SAFETY: the parent placed an open socket at this descriptor for this process alone.
        let s = unsafe { UnixStream::from_raw_fd(spec.1) };
        s.set_nonblocking(true)
            .map_err(|e| Failure::runtime(format!("bench: nonblocking socket: {e}")))?;
        socks.push((spec.0, s));
    }
    let msg_len = HEADER_BYTES + n * 32;
    let pos = grid(k, n);
    let vel = SwarmPositions::zeros(n);
    let mut out = Vec::with_capacity(msg_len);
    let mut inbufs: Vec<Vec<u8>> = socks.iter().map(|_| vec![0u8; msg_len]).collect();
    let mut theirs: Vec<(SwarmPositions, SwarmPositions)> = socks
        .iter()
        .map(|_| (SwarmPositions::zeros(n), SwarmPositions::zeros(n)))
        .collect();
    let laps = time_rounds(a.rounds, |round| {
        serialise(&mut out, round, k, &pos, &vel);
        let slept = exchange(&mut socks, &out, &mut inbufs)?;
        for (buf, (p, v)) in inbufs.iter().zip(theirs.iter_mut()) {
            let got = deserialise(buf, p, v)?;
            if got != round {
                return Err(Failure::runtime(format!(
                    "bench: peer {k} got state {got} while {round} was due"
                )));
            }
        }
        Ok(slept)
    })?;
    write_laps(&a.out_file()?, &laps)?;
    Ok(exit::OK)
}

/// round, swarm, count, layout hash: what the state header says that matters here.
const HEADER_BYTES: usize = 32;

fn serialise(out: &mut Vec<u8>, round: u64, k: usize, pos: &SwarmPositions, vel: &SwarmPositions) {
    out.clear();
    out.extend_from_slice(&round.to_le_bytes());
    out.extend_from_slice(&(k as u64).to_le_bytes());
    out.extend_from_slice(&(pos.len() as u64).to_le_bytes());
    out.extend_from_slice(&LAYOUT_HASH.to_le_bytes());
    for i in 0..pos.len() {
        for v in [pos.xs[i], pos.ys[i], vel.xs[i], vel.ys[i]] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

fn deserialise(
    buf: &[u8],
    pos: &mut SwarmPositions,
    vel: &mut SwarmPositions,
) -> Result<u64, Failure> {
    let word = |i: usize| u64::from_le_bytes(buf[i * 8..i * 8 + 8].try_into().unwrap_or([0; 8]));
    let (round, count, hash) = (word(0), word(2) as usize, word(3));
    if hash != LAYOUT_HASH || HEADER_BYTES + count * 32 != buf.len() {
        return Err(Failure::runtime("bench: a malformed baseline message"));
    }
    let f = |i: usize| {
        let at = HEADER_BYTES + i * 8;
        f64::from_le_bytes(buf[at..at + 8].try_into().unwrap_or([0; 8]))
    };
    pos.xs.clear();
    pos.ys.clear();
    vel.xs.clear();
    vel.ys.clear();
    for i in 0..count {
        pos.xs.push(f(4 * i));
        pos.ys.push(f(4 * i + 1));
        vel.xs.push(f(4 * i + 2));
        vel.ys.push(f(4 * i + 3));
    }
    Ok(round)
}

/// Writes `out` to every peer and reads one whole message from each, interleaved with poll(2)
/// so that two peers sending large states at once never block each other; true if it had to
/// sleep in poll.
fn exchange(
    socks: &mut [(usize, UnixStream)],
    out: &[u8],
    inbufs: &mut [Vec<u8>],
) -> Result<bool, Failure> {
    let mut slept = false;
    let mut sent = vec![0usize; socks.len()];
    let mut got = vec![0usize; socks.len()];
    let deadline = Instant::now() + STALL;
    loop {
        let mut progress = false;
        for (i, (_, s)) in socks.iter_mut().enumerate() {
            while sent[i] < out.len() {
                match s.write(&out[sent[i]..]) {
                    Ok(0) => return Err(Failure::runtime("bench: a baseline peer hung up")),
                    Ok(w) => {
                        sent[i] += w;
                        progress = true;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(Failure::runtime(format!("bench: socket write: {e}"))),
                }
            }
            let buf = &mut inbufs[i];
            while got[i] < buf.len() {
                match s.read(&mut buf[got[i]..]) {
                    Ok(0) => return Err(Failure::runtime("bench: a baseline peer hung up")),
                    Ok(r) => {
                        got[i] += r;
                        progress = true;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(Failure::runtime(format!("bench: socket read: {e}"))),
                }
            }
        }
        let done = sent.iter().all(|&s| s == out.len())
            && got.iter().zip(inbufs.iter()).all(|(&g, b)| g == b.len());
        if done {
            return Ok(slept);
        }
        if progress {
            continue;
        }
        if Instant::now() >= deadline {
            return Err(Failure::runtime("bench: a baseline exchange stalled"));
        }
        // Nothing moved: sleep in the kernel until a socket can take or give bytes.
        let mut fds: Vec<libc::pollfd> = socks
            .iter()
            .enumerate()
            .map(|(i, (_, s))| libc::pollfd {
                fd: s.as_raw_fd(),
                events: (if sent[i] < out.len() {
                    libc::POLLOUT
                } else {
                    0
                }) | (if got[i] < inbufs[i].len() {
                    libc::POLLIN
                } else {
                    0
                }),
                revents: 0,
            })
            .collect();
        slept = true;
        // SAFETY: `fds` is a valid array of `fds.len()` pollfd structs for the whole call.
        let rc = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, 1000) };
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(Failure::runtime(format!("bench: poll: {e}")));
            }
        }
    }
}
