//! lbcs-agent: one swarm of a distributed run. Each round it reads the states of every swarm
//! labelled r from shared memory, computes its own individuals' controllers from L(x), and
//! publishes its state labelled r + 1 — never beyond the world's horizon.

use std::time::Duration;

use clap::Parser;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::integrate::{self, FixedStepper};
use lbcs::ipc::{self, StateQos, Svc, Wake};
use lbcs::join::{self, LIVENESS_PERIOD};
use lbcs::model::SwarmPositions;
use lbcs::scenario::Integrator;
use lbcs::wire::{Individual, LAYOUT_HASH, Phase, StateHeader};

#[derive(Parser, Debug)]
#[command(
    name = "lbcs-agent",
    version,
    about = "One swarm of a distributed lbcs run (spawned by lbcs-world)"
)]
struct Cli {
    /// Run id (lbcs-world prints it; it selects the run's iceoryx2 domain).
    #[arg(long)]
    run: String,
    /// Swarm to serve: its name or its index in the scenario.
    #[arg(long)]
    swarm: String,
    /// How long to wait for the run's world to answer, in milliseconds.
    #[arg(long, default_value_t = 10_000)]
    join_timeout_ms: u64,
    /// Pretend to speak another wire layout (hex); only for testing the refusal.
    #[arg(long, hide = true, value_parser = parse_hex)]
    layout_hash: Option<u64>,
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
    #[arg(short, long, action = clap::ArgAction::Count)]
    quiet: u8,
}

fn parse_hex(s: &str) -> Result<u64, String> {
    u64::from_str_radix(s.trim_start_matches("0x"), 16).map_err(|e| e.to_string())
}

fn main() {
    let cli = Cli::parse();
    lbcs::cli::init_logging(cli.verbose, cli.quiet);
    lbcs::cli::exit_with(run(&cli));
}

fn run(cli: &Cli) -> CommandResult {
    ipc::validate_run_id(&cli.run)?;
    let cfg = ipc::config_for(&cli.run)?;
    let node = ipc::node(&cfg, &format!("lbcs-agent:{}", cli.swarm))?;
    let (mut world, r) = join::join(
        &node,
        &cfg,
        &cli.run,
        Duration::from_millis(cli.join_timeout_ms),
        cli.layout_hash,
    )?;
    let k = r.swarm_index(&cli.swarm).ok_or_else(|| {
        let names: Vec<&str> = r.scenario.swarm.iter().map(|s| s.name.as_str()).collect();
        Failure::bad_input(format!(
            "error: flag `--swarm`: `{}` names no swarm of run `{}`\n  fix: use one of {} or an index 0..{}",
            cli.swarm,
            cli.run,
            names.join(", "),
            names.len() - 1
        ))
    })?;
    let method = r.scenario.time.integrator;
    if method == Integrator::Dopri5 {
        return Err(Failure::bad_input(
            "error: field `time.integrator`: dopri5 is not available in distributed runs yet\n  fix: use rk4 or euler with `run`, or dopri5 with `reference`",
        ));
    }
    let swarms = r.model.swarm_count();
    let qos = StateQos {
        swarms,
        window: r.scenario.lockstep.window as usize,
    };
    let name = r.scenario.swarm[k].name.clone();
    let n = r.start[k].len();

    let mut peers = Vec::new();
    for l in (0..swarms).filter(|&l| l != k) {
        let svc = ipc::state_service(&node, l, qos)?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(qos.buffer().min(4))
            .create()
            .map_err(|e| Failure::runtime(format!("cannot subscribe to swarm {l}: {e:?}")))?;
        let events = ipc::event_service(&node, &ipc::names::agent_events(l))?;
        let notifier = ipc::notifier(&events)?;
        peers.push(Peer {
            index: l,
            sub,
            notifier,
            _svc: svc,
            _events: events,
        });
    }
    // Subscribed to every peer before publishing: the world starts the run once every state
    // service has its publisher, and an agent's publisher must imply its subscriptions (a
    // watcher's subscription may make the subscriber counts look complete early).
    let own_service = ipc::state_service(&node, k, qos)?;
    let publisher = own_service
        .publisher_builder()
        .initial_max_slice_len(n)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(|e| {
            Failure::bad_input(format!(
                "error: flag `--swarm`: swarm `{name}` of run `{}` already has an agent ({e:?})\n  fix: each swarm takes exactly one agent; stop the other one first",
                cli.run
            ))
        })?;
    let monitor_events = ipc::event_service(&node, ipc::names::MONITOR_EVENTS)?;
    let monitor = ipc::notifier(&monitor_events)?;
    let own_events = ipc::event_service(&node, &ipc::names::agent_events(k))?;
    let inbox = ipc::Inbox::new(&own_events)?;
    let guard = inbox.attach()?;
    world.notify_world();
    tracing::info!("agent `{name}` ({n} individuals) joined run {}", cli.run);

    // Wait for the world's go: every process of the run is connected.
    loop {
        let clock = world.poll()?;
        match Phase::from_u32(clock.phase) {
            Phase::Running => break,
            Phase::Stop => return Ok(exit::OK),
            Phase::Joining => {}
        }
        world.check_wake(inbox.wait(&guard, LIVENESS_PERIOD)?)?;
    }

    let dt = r.scenario.time.dt;
    let final_round = world.clock.final_round;
    let window = u64::from(world.clock.window.max(1));
    let notify_every = (window / 2).max(1);
    let mut stepper = FixedStepper::new(method, dt, &r.start[k]);
    let mut positions: Vec<SwarmPositions> = r.start.clone();
    let mut next = SwarmPositions::zeros(n);
    let mut grad = SwarmPositions::zeros(n);
    let mut vel = SwarmPositions::zeros(n);
    let pid = std::process::id();

    let publish =
        |round: u64, pos: &SwarmPositions, vel: &SwarmPositions, prev_t: f64, prev_s: f64| {
            let at = integrate::fixed_round_pos(method, dt, round);
            let centre = r.model.centre(k, pos);
            let header = StateHeader {
                layout_hash: LAYOUT_HASH,
                round,
                step: at.step,
                swarm: k as u32,
                stage: at.stage,
                count: n as u32,
                pid,
                t: at.t,
                dt,
                cx: centre.centroid.x,
                cy: centre.centroid.y,
                prev_t,
                prev_s,
                error_sum: 0.0,
                proposed_dt: 0.0,
            };
            let mut sample = publisher
                .loan_slice_uninit(n)
                .map_err(|e| Failure::runtime(format!("cannot loan a state sample: {e:?}")))?;
            *sample.user_header_mut() = header;
            let sample = sample.write_from_fn(|i| Individual {
                x: pos.xs[i],
                y: pos.ys[i],
                vx: vel.xs[i],
                vy: vel.ys[i],
            });
            sample
                .send()
                .map_err(|e| Failure::runtime(format!("cannot publish state {round}: {e:?}")))?;
            Ok::<(), Failure>(())
        };
    let wake_peers = |peers: &[Peer]| {
        for p in peers {
            let _ = p.notifier.notify();
        }
    };

    publish(0, &r.start[k], &vel, f64::NAN, f64::NAN)?;
    wake_peers(&peers);
    let _ = monitor.notify();

    let mut round = 0u64;
    // Reused every round: no allocation on the per-round path.
    let mut centres = Vec::with_capacity(swarms);
    let mut round_times = RoundTimes::new(final_round);
    let mut have = vec![false; peers.len()];
    let mut horizon_notified = u64::MAX;
    loop {
        // Wait for permission (the horizon) and for every peer's state labelled `round`.
        loop {
            let clock = world.poll()?;
            if Phase::from_u32(clock.phase) == Phase::Stop {
                round_times.report(&name);
                return Ok(exit::OK);
            }
            for (p, got) in peers.iter().zip(have.iter_mut()) {
                if !*got {
                    *got =
                        ipc::receive_label(&p.sub, p.index, round, Some(&mut positions[p.index]))?;
                }
            }
            let allowed = round < final_round && round < clock.horizon;
            if allowed && have.iter().all(|&h| h) {
                break;
            }
            if !allowed && horizon_notified != round {
                // Blocked on the horizon: make sure the monitor knows there is work.
                let _ = monitor.notify();
                horizon_notified = round;
            }
            let wake = inbox.wait(&guard, LIVENESS_PERIOD)?;
            if wake == Wake::Timeout {
                let _ = publisher.update_connections();
            }
            world.check_wake(wake)?;
        }

        let at = integrate::fixed_round_pos(method, dt, round);
        centres.clear();
        centres.extend(
            positions
                .iter()
                .enumerate()
                .map(|(l, p)| r.model.centre(l, p)),
        );
        let eval = r.model.eval_swarm(k, &positions, &centres, &mut grad);
        r.model.gradient_to_velocity(k, &grad, &mut vel);
        stepper.advance(at.stage, &vel, &mut next);
        round += 1;
        publish(round, &next, &vel, eval.t, eval.s)?;
        round_times.lap();
        std::mem::swap(&mut positions[k], &mut next);
        have.fill(false);
        wake_peers(&peers);
        if round.is_multiple_of(notify_every)
            || round >= world.clock.horizon
            || round == final_round
        {
            let _ = monitor.notify();
        }
    }
}

/// Wall time between successive publications: what a round costs, waits included.
struct RoundTimes {
    last: std::time::Instant,
    micros: Vec<u32>,
}

impl RoundTimes {
    fn new(rounds: u64) -> Self {
        RoundTimes {
            last: std::time::Instant::now(),
            micros: Vec::with_capacity(rounds.min(1 << 22) as usize),
        }
    }

    fn lap(&mut self) {
        let now = std::time::Instant::now();
        let us = now
            .duration_since(self.last)
            .as_micros()
            .min(u128::from(u32::MAX)) as u32;
        if self.micros.len() < self.micros.capacity() {
            self.micros.push(us);
        }
        self.last = now;
    }

    fn report(&mut self, name: &str) {
        if self.micros.is_empty() {
            return;
        }
        self.micros.sort_unstable();
        let q = |f: f64| self.micros[((self.micros.len() - 1) as f64 * f) as usize];
        tracing::info!(
            "agent `{name}`: {} rounds; round time median {} µs, p99 {} µs, max {} µs",
            self.micros.len(),
            q(0.5),
            q(0.99),
            q(1.0)
        );
    }
}

struct Peer {
    index: usize,
    sub: ipc::StateSubscriber,
    notifier: Notifier<Svc>,
    _svc: ipc::StateService,
    _events: ipc::EventService,
}
