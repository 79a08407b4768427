//! (a) The floor: raw iceoryx2 one-way latency between two processes, half the round trip
//! of a ping-pong of one `u64`, with event-driven waits (the WaitSet the lbcs processes use)
//! and with busy polling (both sides spin; the only spinning in lbcs). Across the tunnel
//! (feature `tunnel`), the same ping-pong runs between two domains joined by two links.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use lbcs::error::{CommandResult, Context, Failure, exit};
use lbcs::join::Recheck;
use lbcs::transport::{self, Domain, Participant, Svc, Wake};

use super::common::{PeerArgs, Spawned, cores};
use super::stats::{Latency, Recorder};
use crate::floor_services::{MAIN_EVENTS, PEER_EVENTS, PING, PONG, channel};
use lbcs::affinity::pin_to_cpu;

const MAIN_NODE: &str = "lbcs-bench-main";
/// A wait longer than this means the other side is gone.
const STALL: Duration = Duration::from_secs(10);
/// Across the tunnel the main pings this value until the peer echoes it: the first pings
/// may be lost while the tunnel's Zenoh routes form. It counts for no round.
const PROBE: u64 = u64::MAX;

/// The wait for an answer when nothing arrives: a second on one host; across domains the
/// lbcs processes' re-check ([`lbcs::join::Recheck`]), as a notification may overtake its
/// sample in the tunnel.
const IDLE: Duration = Duration::from_secs(1);

fn port_err(what: &str, e: impl std::fmt::Debug) -> Failure {
    Failure::runtime(format!("bench: cannot create {what}: {e:?}"))
}

/// One floor measurement in the domain of `run_id`: `busy` selects busy polling; busy or
/// `pin`, the two processes run on CPUs 0 and 1.
pub fn measure(run_id: &str, busy: bool, pin: bool, trips: usize) -> Result<Latency, Failure> {
    measure_in(run_id, None, busy, pin, trips)
}

/// The event-driven floor between domain `a` (this process) and domain `b` (the peer) of
/// `run_id`, joined by the tunnel of two links the caller runs: the tunnel's one-way latency.
#[cfg(feature = "tunnel")]
pub fn measure_across_tunnel(run_id: &str, trips: usize) -> Result<Latency, Failure> {
    measure_in(run_id, Some(("a", "b")), false, false, trips)
}

/// `domains`: this process's and the peer's, for a ping-pong across the tunnel.
fn measure_in(
    run_id: &str,
    domains: Option<(&str, &str)>,
    busy: bool,
    pin: bool,
    trips: usize,
) -> Result<Latency, Failure> {
    let across = domains.is_some();
    let domain = Domain::new(run_id, domains.map(|d| d.0))?;
    let node = Participant::new(&domain, MAIN_NODE)?;
    let ping_svc = channel(&node, PING)?;
    let pong_svc = channel(&node, PONG)?;
    let ping = ping_svc
        .publisher_builder()
        .create()
        .map_err(|e| port_err("ping publisher", e))?;
    let pong = pong_svc
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("pong subscriber", e))?;
    let main_events = node.event_service(MAIN_EVENTS)?;
    let peer_events = node.event_service(PEER_EVENTS)?;
    let inbox = node.inbox(&main_events, transport::Bell::None)?;
    let guard = inbox.attach()?;
    let to_peer = node.notifier(&peer_events, transport::Bell::None)?;

    let warm = super::stats::warmup(trips);
    let total = trips + warm;
    // Two spinning processes on two cores: one core each, so neither preempts the other.
    let pin = (busy || pin) && cores() >= 2;
    let args = peer_args(run_id, busy, total, domains.map(|d| d.1), pin);
    let mut peer = Spawned::peer(&args)?;
    // Ready when the peer's ports exist (it notifies us once it has created them); across
    // the tunnel, whose ports are there from the start, when the peer answers.
    let connected = || {
        ping_svc.dynamic_config().number_of_subscribers() == 1
            && pong_svc.dynamic_config().number_of_publishers() == 1
    };
    if across {
        probe(&ping, &to_peer, &pong, &inbox, &guard, &mut peer)?;
    }
    if !across {
        await_peer(connected, &inbox, &guard, &mut peer)?;
    }
    let saved = if pin { pin_to_cpu(0) } else { None };
    let mut rec = Recorder::new();
    let result = (|| {
        for i in 0..total as u64 {
            let t0 = Instant::now();
            ping.send_copy(i).or_runtime("bench: ping failed")?;
            if !busy {
                to_peer.notify();
            }
            let answer = if busy {
                spin_receive(&pong)?
            } else {
                wait_receive(&pong, &inbox, &guard, &mut peer, across)?
            };
            let rtt = t0.elapsed().as_nanos() as u64;
            if answer != i {
                return Err(Failure::runtime(format!(
                    "bench: pong {answer} answered ping {i}"
                )));
            }
            if i as usize >= warm {
                rec.record(rtt / 2);
            }
        }
        Ok(())
    })();
    if let Some(mask) = saved {
        mask.restore();
    }
    result?;
    peer.wait_ok()?;
    rec.summary()
        .ok_or_else(|| Failure::runtime("bench: no floor samples"))
}

/// The floor peer's command line: `total` trips, `theirs` its domain across the tunnel,
/// `pin` it on CPU 1.
fn peer_args(
    run_id: &str,
    busy: bool,
    total: usize,
    theirs: Option<&str>,
    pin: bool,
) -> Vec<String> {
    let mode = if busy { "floor-busy" } else { "floor-event" };
    let mut args = vec![
        "--kind".to_string(),
        mode.into(),
        "--run-id".into(),
        run_id.into(),
        "--rounds".into(),
        total.to_string(),
    ];
    if let Some(theirs) = theirs {
        args.extend(["--domain".into(), theirs.into()]);
    }
    if pin {
        args.extend(["--cpu".into(), "1".into()]);
    }
    args
}

/// Waits until `connected` (the peer's ports exist), as long as the peer lives.
fn await_peer(
    connected: impl Fn() -> bool,
    inbox: &transport::Inbox,
    guard: &WaitSetGuard<'_, '_, Svc>,
    peer: &mut Spawned,
) -> Result<(), Failure> {
    let deadline = Instant::now() + STALL;
    while !connected() {
        peer.check_alive()?;
        if Instant::now() >= deadline {
            return Err(Failure::runtime("bench: the floor peer did not connect"));
        }
        if inbox.wait(guard, Duration::from_millis(100))? == Wake::Terminate {
            return Err(interrupted());
        }
    }
    Ok(())
}

/// Pings [`PROBE`] until the peer across the tunnel echoes it: then both directions carry.
fn probe(
    ping: &iceoryx2::port::publisher::Publisher<Svc, u64, ()>,
    to_peer: &transport::Notifier,
    pong: &iceoryx2::port::subscriber::Subscriber<Svc, u64, ()>,
    inbox: &transport::Inbox,
    guard: &WaitSetGuard<'_, '_, Svc>,
    peer: &mut Spawned,
) -> Result<(), Failure> {
    let deadline = Instant::now() + STALL;
    loop {
        ping.send_copy(PROBE).or_runtime("bench: ping failed")?;
        to_peer.notify();
        if inbox.wait(guard, Duration::from_millis(50))? == Wake::Terminate {
            return Err(interrupted());
        }
        while let Some(s) = pong.receive().or_runtime("bench: receive failed")? {
            if *s.payload() == PROBE {
                return Ok(());
            }
        }
        peer.check_alive()?;
        if Instant::now() >= deadline {
            return Err(Failure::runtime(
                "bench: no answer from the floor peer across the tunnel",
            ));
        }
    }
}

fn interrupted() -> Failure {
    Failure {
        code: exit::INTERRUPTED,
        message: "interrupted".into(),
    }
}

fn spin_receive(
    sub: &iceoryx2::port::subscriber::Subscriber<Svc, u64, ()>,
) -> Result<u64, Failure> {
    let start = Instant::now();
    let mut polls = 0u32;
    loop {
        if let Some(s) = sub.receive().or_runtime("bench: receive failed")? {
            return Ok(*s.payload());
        }
        polls = polls.wrapping_add(1);
        if polls.is_multiple_of(1 << 16) && start.elapsed() > STALL {
            return Err(Failure::runtime("bench: the other side stopped answering"));
        }
        std::hint::spin_loop();
    }
}

fn wait_receive(
    sub: &iceoryx2::port::subscriber::Subscriber<Svc, u64, ()>,
    inbox: &transport::Inbox,
    guard: &WaitSetGuard<'_, '_, Svc>,
    peer: &mut Spawned,
    across: bool,
) -> Result<u64, Failure> {
    let start = Instant::now();
    let mut waits = Recheck::new(IDLE);
    loop {
        while let Some(s) = sub.receive().or_runtime("bench: receive failed")? {
            // A late echo of the probe, still in the tunnel when the rounds began.
            if *s.payload() != PROBE {
                return Ok(*s.payload());
            }
        }
        let wake = inbox.wait(guard, waits.timeout())?;
        match wake {
            Wake::Terminate => return Err(interrupted()),
            Wake::Timeout => peer.check_alive()?,
            Wake::Event => {}
        }
        if across {
            waits.after(wake);
        }
        if start.elapsed() > STALL {
            return Err(Failure::runtime("bench: the floor peer stopped answering"));
        }
    }
}

/// The peer side: answers every ping with a pong of the same value, `rounds` times.
pub fn peer(a: &PeerArgs, busy: bool) -> CommandResult {
    if let Some(cpu) = a.cpu {
        pin_to_cpu(cpu);
    }
    let across = a.domain.is_some();
    let domain = Domain::new(&a.run_id, a.domain.as_deref())?;
    let node = Participant::new(&domain, "lbcs-bench-peer")?;
    let ping_svc = channel(&node, PING)?;
    let pong_svc = channel(&node, PONG)?;
    let ping = ping_svc
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("ping subscriber", e))?;
    let pong = pong_svc
        .publisher_builder()
        .create()
        .map_err(|e| port_err("pong publisher", e))?;
    let main_events = node.event_service(MAIN_EVENTS)?;
    let peer_events = node.event_service(PEER_EVENTS)?;
    let inbox = node.inbox(&peer_events, transport::Bell::None)?;
    let guard = inbox.attach()?;
    let to_main = node.notifier(&main_events, transport::Bell::None)?;
    to_main.notify();
    let mut answered = 0;
    let mut last = Instant::now();
    let mut waits = Recheck::new(IDLE);
    while answered < a.rounds {
        if busy {
            let v = spin_receive(&ping)?;
            pong.send_copy(v).or_runtime("bench: pong failed")?;
            answered += 1;
            continue;
        }
        while let Some(s) = ping.receive().or_runtime("bench: receive failed")? {
            pong.send_copy(*s.payload())
                .or_runtime("bench: pong failed")?;
            to_main.notify();
            if *s.payload() != PROBE {
                answered += 1;
            }
            last = Instant::now();
        }
        if answered >= a.rounds {
            break;
        }
        let wake = inbox.wait(&guard, waits.timeout())?;
        match wake {
            Wake::Terminate => return Err(interrupted()),
            _ if last.elapsed() > STALL => {
                return Err(Failure::runtime("bench: the floor main stopped pinging"));
            }
            _ => {}
        }
        if across {
            waits.after(wake);
        }
    }
    Ok(exit::OK)
}
