//! (a) The floor: raw iceoryx2 one-way latency between two processes, half the round trip
//! of a ping-pong of one `u64`, with event-driven waits (the WaitSet the lbcs processes use)
//! and with busy polling (both sides spin; the only spinning in lbcs).

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::ipc::{self, Svc, Wake};

use super::stats::{Latency, Recorder};
use super::{PeerArgs, Spawned, pin_to_cpu};

const MAIN_NODE: &str = "lbcs-bench-main";
const PING: &str = "lbcs/bench/ping";
const PONG: &str = "lbcs/bench/pong";
const MAIN_EVENTS: &str = "lbcs/bench/events/main";
const PEER_EVENTS: &str = "lbcs/bench/events/peer";
/// A wait longer than this means the other side is gone.
const STALL: Duration = Duration::from_secs(10);

fn channel(node: &Node<Svc>, name: &str) -> Result<PubSub<Svc, u64, ()>, Failure> {
    let service_name = ServiceName::new(name)
        .map_err(|e| Failure::runtime(format!("invalid service name `{name}`: {e:?}")))?;
    node.service_builder(&service_name)
        .publish_subscribe::<u64>()
        .max_publishers(1)
        .max_subscribers(1)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| Failure::runtime(format!("cannot open `{name}`: {e:?}")))
}

fn port_err(what: &str, e: impl std::fmt::Debug) -> Failure {
    Failure::runtime(format!("bench: cannot create {what}: {e:?}"))
}

/// One floor measurement in the domain of `run_id`: `busy` selects busy polling; busy or
/// `pin`, the two processes run on CPUs 0 and 1.
pub fn measure(run_id: &str, busy: bool, pin: bool, trips: usize) -> Result<Latency, Failure> {
    let cfg = ipc::config_for(run_id, None)?;
    let node = ipc::node(&cfg, MAIN_NODE)?;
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
    let main_events = ipc::event_service(&node, MAIN_EVENTS)?;
    let peer_events = ipc::event_service(&node, PEER_EVENTS)?;
    let inbox = ipc::Inbox::new(&main_events)?;
    let guard = inbox.attach()?;
    let to_peer = ipc::notifier(&peer_events)?;

    let warm = super::stats::warmup(trips);
    let total = trips + warm;
    let mode = if busy { "floor-busy" } else { "floor-event" };
    let mut args = vec![
        "--kind".to_string(),
        mode.into(),
        "--run-id".into(),
        run_id.into(),
        "--rounds".into(),
        total.to_string(),
    ];
    // Two spinning processes on two cores: one core each, so neither preempts the other.
    let cores = super::cores();
    let pin = (busy || pin) && cores >= 2;
    if pin {
        args.extend(["--cpu".into(), "1".into()]);
    }
    let mut peer = Spawned::peer(&args)?;
    // Ready when the peer's ports exist; it notifies us once it has created them.
    let deadline = Instant::now() + STALL;
    while !(ping_svc.dynamic_config().number_of_subscribers() == 1
        && pong_svc.dynamic_config().number_of_publishers() == 1)
    {
        peer.check_alive()?;
        if Instant::now() >= deadline {
            return Err(Failure::runtime("bench: the floor peer did not connect"));
        }
        if inbox.wait(&guard, Duration::from_millis(100))? == Wake::Terminate {
            return Err(interrupted());
        }
    }
    let saved = if pin { pin_to_cpu(0) } else { None };
    let mut rec = Recorder::new();
    let result = (|| {
        for i in 0..total as u64 {
            let t0 = Instant::now();
            ping.send_copy(i)
                .map_err(|e| Failure::runtime(format!("bench: ping failed: {e:?}")))?;
            if !busy {
                let _ = to_peer.notify();
            }
            let answer = if busy {
                spin_receive(&pong)?
            } else {
                wait_receive(&pong, &inbox, &guard, &mut peer)?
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
        super::restore_affinity(&mask);
    }
    result?;
    peer.wait_ok()?;
    rec.summary()
        .ok_or_else(|| Failure::runtime("bench: no floor samples"))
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
        if let Some(s) = sub
            .receive()
            .map_err(|e| Failure::runtime(format!("bench: receive failed: {e:?}")))?
        {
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
    inbox: &ipc::Inbox,
    guard: &WaitSetGuard<'_, '_, Svc>,
    peer: &mut Spawned,
) -> Result<u64, Failure> {
    let start = Instant::now();
    loop {
        if let Some(s) = sub
            .receive()
            .map_err(|e| Failure::runtime(format!("bench: receive failed: {e:?}")))?
        {
            return Ok(*s.payload());
        }
        match inbox.wait(guard, Duration::from_secs(1))? {
            Wake::Terminate => return Err(interrupted()),
            Wake::Timeout => peer.check_alive()?,
            Wake::Event => {}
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
    let cfg = ipc::config_for(&a.run_id, None)?;
    let node = ipc::node(&cfg, "lbcs-bench-peer")?;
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
    let main_events = ipc::event_service(&node, MAIN_EVENTS)?;
    let peer_events = ipc::event_service(&node, PEER_EVENTS)?;
    let inbox = ipc::Inbox::new(&peer_events)?;
    let guard = inbox.attach()?;
    let to_main = ipc::notifier(&main_events)?;
    let _ = to_main.notify();
    let mut answered = 0;
    let mut last = Instant::now();
    while answered < a.rounds {
        if busy {
            let v = spin_receive(&ping)?;
            pong.send_copy(v)
                .map_err(|e| Failure::runtime(format!("bench: pong failed: {e:?}")))?;
            answered += 1;
            continue;
        }
        while let Some(s) = ping
            .receive()
            .map_err(|e| Failure::runtime(format!("bench: receive failed: {e:?}")))?
        {
            pong.send_copy(*s.payload())
                .map_err(|e| Failure::runtime(format!("bench: pong failed: {e:?}")))?;
            let _ = to_main.notify();
            answered += 1;
            last = Instant::now();
        }
        if answered >= a.rounds {
            break;
        }
        match inbox.wait(&guard, Duration::from_secs(1))? {
            Wake::Terminate => return Err(interrupted()),
            _ if last.elapsed() > STALL => {
                return Err(Failure::runtime("bench: the floor main stopped pinging"));
            }
            _ => {}
        }
    }
    Ok(exit::OK)
}
