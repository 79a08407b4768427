//! An embedded iceoryx2 link tunnel over zenoh, driven the way lbcs would drive it:
//! propagate on every wake (reactive carrier, --listener-style event services, a short
//! fallback tick against lost wake-ups) and discover only every `--discover-ms`.
//!
//! usage: lbcs-tunnel-embed --prefix P --zenoh FILE [--tick-ms 1] [--discover-ms 100]
//!        [--allow PATTERN]... [--listener EVENT_SERVICE]... [--history N] [--buffer N]
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_backend::AllowList;
use iceoryx2_link_tunnel::Tunnel;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut prefix = String::new();
    let mut zenoh_file = String::new();
    let (mut tick_ms, mut discover_ms, mut history, mut buffer) = (1u64, 100u64, 32usize, 32usize);
    let (mut allow, mut listeners) = (Vec::new(), Vec::new());
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut v = || args.next().expect("flag value");
        match a.as_str() {
            "--prefix" => prefix = v(),
            "--zenoh" => zenoh_file = v(),
            "--tick-ms" => tick_ms = v().parse()?,
            "--discover-ms" => discover_ms = v().parse()?,
            "--history" => history = v().parse()?,
            "--buffer" => buffer = v().parse()?,
            "--allow" => allow.push(v()),
            "--listener" => listeners.push(v()),
            _ => return Err(format!("unknown flag {a}").into()),
        }
    }
    // The domain, and the settings of the mirrors this tunnel creates (lbcs knows them).
    let mut cfg = iceoryx2::config::Config::default();
    cfg.global.prefix = FileName::new(prefix.as_bytes())?;
    let ps = &mut cfg.defaults.publish_subscribe;
    ps.max_publishers = 2;
    ps.max_subscribers = 64;
    ps.max_nodes = 72;
    ps.publisher_history_size = history;
    ps.subscriber_max_buffer_size = buffer;
    ps.subscriber_max_borrowed_samples = 2;
    ps.enable_safe_overflow = true;
    let ev = &mut cfg.defaults.event;
    ev.max_notifiers = 64;
    ev.max_listeners = 2;
    ev.max_nodes = 72;

    let node = NodeBuilder::new().config(&cfg).create::<ipc::Service>()?;
    let zcfg = zenoh::Config::from_file(&zenoh_file).map_err(|e| format!("zenoh config: {e}"))?;
    let carrier = ZenohCarrier::create(zcfg).map_err(|e| format!("carrier: {e:?}"))?;
    let mut link = Link::new(node, Tunnel::new(carrier, &cfg));
    if !allow.is_empty() {
        let list = AllowList::new(&allow);
        link = link.with_filter(move |n: &ServiceName| list.admits(n.as_str()));
    }
    let wake = link.listener().map_err(|e| format!("wake: {e:?}"))?;
    let mut user = Vec::new();
    for name in &listeners {
        let svc = link
            .node()
            .service_builder(&ServiceName::new(name)?)
            .event()
            .open_or_create()
            .map_err(|e| format!("listener {name}: {e:?}"))?;
        user.push(svc.listener_builder().create().map_err(|e| format!("{e:?}"))?);
    }
    let ws = WaitSetBuilder::new().create::<ipc::Service>()?;
    let _g1 = ws.attach_notification(&wake)?;
    let _gu: Vec<_> = user.iter().map(|l| ws.attach_notification(l)).collect::<Result<_, _>>()?;
    let _gt = ws.attach_interval(Duration::from_millis(tick_ms))?;
    eprintln!("tunnel {prefix}: tick {tick_ms} ms, discovery every {discover_ms} ms");
    let mut last_discovery = Instant::now() - Duration::from_secs(1);
    let (mut spins, mut discoveries) = (0u64, 0u64);
    let started = Instant::now();
    loop {
        let r = ws.wait_and_process_once(|_| CallbackProgression::Continue)?;
        if matches!(r, WaitSetRunResult::TerminationRequest) {
            break;
        }
        let _ = wake.try_wait(|_| {});
        for l in &user {
            let _ = l.try_wait(|_| {});
        }
        if last_discovery.elapsed() >= Duration::from_millis(discover_ms) {
            last_discovery = Instant::now();
            discoveries += 1;
            if let Err(e) = link.discover() {
                eprintln!("discovery failed: {e}");
            }
        }
        if let Err(e) = link.propagate() {
            eprintln!("propagation failed: {e}");
        }
        spins += 1;
    }
    eprintln!(
        "tunnel {prefix}: {spins} propagations, {discoveries} discoveries in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
