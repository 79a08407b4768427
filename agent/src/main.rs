//! lbcs-agent: one swarm of a distributed run. Each round it reads the states of every swarm
//! labelled r from shared memory, computes its own individuals' controllers from L(x), and
//! publishes its state labelled r + 1 — never beyond the world's horizon.

use std::time::Duration;

use clap::Parser;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use lbcs::error::{CommandResult, Failure, exit};
use lbcs::fault::{AgentFault, FaultAction};
use lbcs::integrate::{self, AdaptiveClock, Dopri5Stepper, FixedStepper, Integrator, TrialEnd};
use lbcs::join;
use lbcs::model::{SwarmEval, SwarmPositions};
use lbcs::protocol::{Individual, LAYOUT_HASH, Phase, StateHeader, TrialHeader};
use lbcs::transport::{self, Participant, StateQos};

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
    /// This host's iceoryx2 domain in a run spread over several hosts (see `lbcs-world link`);
    /// every process of such a run names the domain of its host.
    #[arg(long)]
    domain: Option<String>,
    /// How long to wait for the run's world to answer, in milliseconds.
    #[arg(long, default_value_t = 10_000)]
    join_timeout_ms: u64,
    /// Rejoin a run in progress: rebuild the state of a lost predecessor from what the world
    /// hands over in shared memory (the world passes this when it restarts an agent; an agent
    /// that finds the run under way does so without it).
    #[arg(long)]
    resume: bool,
    /// A fault this agent carries out itself, `ACTION TARGET at_step=N [duration_ms=MS]`
    /// (delay, drop, nan, panic); the world passes it from the run's fault plan.
    #[arg(long = "fault", hide = true, value_parser = AgentFault::parse_flag)]
    faults: Vec<AgentFault>,
    /// Pretend to speak another wire layout (hex); only for testing the refusal.
    #[arg(long, hide = true, value_parser = parse_hex)]
    layout_hash: Option<u64>,
    /// Benchmarks only (`lbcs-world bench`): skip the model evaluation and publish zero
    /// velocities, so a round costs only the exchange.
    #[arg(long, hide = true)]
    null_controller: bool,
    /// Pin this agent to the S-th (mod n) of the n CPUs it may run on. `lbcs-world run`
    /// passes it: slot k to agent k to spread the agents (`--pin`), slot 0 to every agent to
    /// pack them onto one CPU (`--placement pack`).
    #[arg(long, hide = true, value_name = "S")]
    cpu_slot: Option<usize>,
    /// Benchmarks only: write every round, one per line: its time (ns between publications)
    /// and the part of it spent waiting for the horizon and the peers' states (ns).
    #[arg(long, hide = true)]
    round_times: Option<std::path::PathBuf>,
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
    let node = Participant::start(
        &cli.run,
        cli.domain.as_deref(),
        &format!("lbcs-agent:{}", cli.swarm),
    )?;
    let (mut world, r) = join::join(
        &node,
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
    let swarms = r.model.swarm_count();
    let qos = StateQos::of(&r);
    let name = r.scenario.swarm[k].name.clone();
    let n = r.start[k].len();
    // The world starts a run only once every agent has its ports, so one that finds the run
    // going is the successor of a lost agent: the world's own restart passes `--resume`, a
    // successor started on another host (by hand or by its supervisor) needs no flag.
    let resume = cli.resume || world.phase() == Phase::Running;
    if resume {
        if !cli.resume {
            tracing::info!(
                "run {} is under way: agent `{name}` takes over from the world's hand-over",
                cli.run
            );
        }
        // A killed predecessor's ports would refuse this agent its publisher.
        node.domain().cleanup_dead_nodes();
    }
    if let Some(slot) = cli.cpu_slot {
        // The main thread does all the rounds; the others only sleep.
        match lbcs::affinity::pin_to_cpu_slot(slot) {
            Some(cpu) => tracing::debug!("agent `{name}`: pinned to CPU {cpu}"),
            None => {
                tracing::warn!("agent `{name}`: cannot pin to CPU slot {slot}; running unpinned")
            }
        }
    }

    let mut peers = Vec::new();
    for l in (0..swarms).filter(|&l| l != k) {
        let svc = node.state_service(l, qos)?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(qos.buffer().min(4))
            .create()
            .map_err(|e| Failure::runtime(format!("cannot subscribe to swarm {l}: {e:?}")))?;
        let events = node.event_service(&transport::names::agent_events(l))?;
        let notifier = node.notifier(&events, transport::Bell::Agent(l))?;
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
    // dopri5: the trial checkpoints a successor of this agent would need.
    let trial_service = match r.scenario.time.integrator {
        Integrator::Dopri5 => Some(node.trial_service(k, qos)?),
        _ => None,
    };
    let trial_publisher = match &trial_service {
        Some(svc) => Some(
            svc.publisher_builder()
                .initial_max_slice_len(n)
                .allocation_strategy(AllocationStrategy::Static)
                .create()
                .map_err(|e| {
                    Failure::runtime(format!("cannot publish the trials of swarm {k}: {e:?}"))
                })?,
        ),
        None => None,
    };
    let own_service = node.state_service(k, qos)?;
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
    let monitor_events = node.event_service(transport::names::MONITOR_EVENTS)?;
    let monitor = node.notifier(&monitor_events, transport::Bell::Monitor)?;
    let own_events = node.event_service(&transport::names::agent_events(k))?;
    let inbox = node.inbox(&own_events, transport::Bell::Agent(k))?;
    let guard = inbox.attach()?;
    let recovery = if resume {
        let svc = node.recovery_service(k, qos)?;
        let sub = svc
            .subscriber_builder()
            .buffer_size(qos.history())
            .create()
            .map_err(|e| {
                Failure::runtime(format!("cannot read the recovery of swarm {k}: {e:?}"))
            })?;
        let trials = match &trial_service {
            Some(_) => {
                let svc = node.trial_recovery_service(k, qos)?;
                let sub = svc
                    .subscriber_builder()
                    .buffer_size(transport::TRIAL_HISTORY)
                    .create()
                    .map_err(|e| {
                        Failure::runtime(format!(
                            "cannot read the trial recovery of swarm {k}: {e:?}"
                        ))
                    })?;
                Some((svc, sub))
            }
            None => None,
        };
        Some((svc, sub, trials))
    } else {
        None
    };
    world.notify_world();
    let spread = node.is_spread_over_hosts();
    let mut announced = std::time::Instant::now();
    if spread {
        world.announce(k);
    }
    tracing::info!("agent `{name}` ({n} individuals) joined run {}", cli.run);

    // Wait for the world's go: every process of the run is connected.
    loop {
        let clock = world.poll()?;
        match Phase::from_u32(clock.phase) {
            Phase::Running => break,
            Phase::Stop => return Ok(exit::OK),
            Phase::Joining => {}
        }
        world.wait(&inbox, &guard)?;
        if spread && announced.elapsed() >= join::ANNOUNCE_PERIOD {
            world.announce(k);
            announced = std::time::Instant::now();
        }
    }

    let final_round = world.clock.final_round;
    let window = u64::from(world.clock.window.max(1));
    let notify_every = (window / 2).max(1);
    let mut integration = Integration::new(&r, k);
    let mut positions: Vec<SwarmPositions> = r.start.clone();
    let mut next = SwarmPositions::zeros(n);
    let mut grad = SwarmPositions::zeros(n);
    let mut vel = SwarmPositions::zeros(n);
    let pid = std::process::id();

    let send_state = |header: &StateHeader, pos: &SwarmPositions, vel: &SwarmPositions| {
        let mut sample = publisher
            .loan_slice_uninit(n)
            .map_err(|e| Failure::runtime(format!("cannot loan a state sample: {e:?}")))?;
        *sample.user_header_mut() = *header;
        transport::write_state(sample, pos, vel)?
            .send()
            .map_err(|e| {
                Failure::runtime(format!("cannot publish state {}: {e:?}", header.round))
            })?;
        Ok::<(), Failure>(())
    };
    // Returns the header it sent, to send the same state again on request.
    let publish = |round: u64,
                   label: &Label,
                   pos: &SwarmPositions,
                   vel: &SwarmPositions,
                   eval: Option<&SwarmEval>| {
        let centre = r.model.centre(k, pos);
        let mut header = StateHeader {
            layout_hash: LAYOUT_HASH,
            round,
            step: label.step,
            swarm: k as u32,
            stage: label.stage,
            count: n as u32,
            pid,
            t: label.t,
            dt: label.dt,
            cx: centre.centroid.x,
            cy: centre.centroid.y,
            prev_t: label.prev_t,
            prev_s: label.prev_s,
            error: label.error,
            ..StateHeader::default()
        };
        header.carry_sets(eval);
        send_state(&header, pos, vel)?;
        Ok::<StateHeader, Failure>(header)
    };
    let wake_peers = |peers: &[Peer]| {
        for p in peers {
            p.notifier.notify();
        }
    };

    let mut faults = cli.faults.clone();
    // Set when this agent has published its last state (the run's end, or a step size
    // underflow that the monitor sees too); it then only waits for the world's stop.
    let mut done = false;
    let mut round = 0u64;
    // The latest state this agent published (its positions and velocities are this swarm's
    // in `positions` and `vel` until the next round is computed).
    let mut last_sent: Option<StateHeader> = None;
    if let Some((_svc, sub, trial_sub)) = &recovery {
        // The world handed over the predecessor's latest samples before starting us.
        let mut samples = Vec::new();
        let mut trials = Vec::new();
        let waited = std::time::Instant::now();
        let resume_deadline = Duration::from_millis(cli.join_timeout_ms);
        loop {
            while let Some(s) = sub
                .receive()
                .map_err(|e| Failure::runtime(format!("cannot read the recovery: {e:?}")))?
            {
                samples.push((*s.user_header(), s.payload().to_vec()));
            }
            if let Some((_, t)) = trial_sub {
                while let Some(s) = t.receive().map_err(|e| {
                    Failure::runtime(format!("cannot read the trial recovery: {e:?}"))
                })? {
                    trials.push((*s.user_header(), s.payload().to_vec()));
                }
            }
            // A dopri5 predecessor that got past its start sample left trial checkpoints too.
            let last = samples.iter().map(|(h, _)| h.round).max();
            let need_trials = trial_sub.is_some() && last.is_some_and(|l| l > 0);
            // Across hosts the world sends its hand-over again and again, each time oldest
            // first, since no history crosses a link and the first sends may be lost. Only a
            // label that does not follow its predecessor (a new send beginning) proves that
            // the latest label was seen; until then the samples may stop short of it.
            let complete = match spread {
                true => burst_seen(&samples),
                false => last.is_some() && (!need_trials || !trials.is_empty()),
            };
            if complete {
                let mut restored = Integration::new(&r, k);
                let (mut own, mut own_vel) = (positions[k].clone(), vel.clone());
                match restored.restore(&samples, &trials, &mut own, &mut own_vel) {
                    Ok(at) => {
                        (integration, positions[k], vel, round) = (restored, own, own_vel, at);
                        break;
                    }
                    // Across hosts a later send of the hand-over may bring what is missing.
                    Err(f) if !spread || waited.elapsed() >= resume_deadline => return Err(f),
                    Err(_) => {}
                }
            }
            if spread && waited.elapsed() >= resume_deadline {
                return Err(Failure::runtime(format!(
                    "error: no complete hand-over of swarm `{name}` arrived within {} ms\n  fix: check that `lbcs-world link` runs on this host and on the world's",
                    resume_deadline.as_millis()
                )));
            }
            // The world's and the peers' publishers deliver history when they next look.
            world.notify_world();
            wake_peers(&peers);
            world.check_wake(inbox.wait(&guard, Duration::from_millis(20))?)?;
        }
        // Publish the whole hand-over again, oldest first, so that this publisher's history
        // holds what the predecessor's did. A kill during a send can leave the last state
        // delivered to some subscribers only; a peer is up to a round behind (it publishes
        // round r + 1 only with every state r in hand); a monitor resumes up to a window and
        // a step back. Those that restarted too subscribe anew and find only what this
        // publisher holds. A subscriber that has a state skips its copy as an older label.
        let mut handed_over: Vec<&(StateHeader, Vec<Individual>)> = samples.iter().collect();
        handed_over.sort_by_key(|(h, _)| h.round);
        handed_over.dedup_by_key(|(h, _)| h.round);
        for (header, payload) in handed_over {
            let what = format!("state {} again", header.round);
            transport::send_copy(&publisher, header, payload, &what)?;
            last_sent = Some(*header);
        }
        wake_peers(&peers);
        monitor.notify();
        tracing::info!("agent `{name}` resumes at round {round}");
    } else {
        let label = integration.start_label();
        let mut start = r.start[k].clone();
        let mut dropped = false;
        if let Some(f) = take_fault(&mut faults, &label) {
            // See the main loop: a dropped publish hangs the agent.
            dropped = f.action == FaultAction::Drop;
            done = dropped;
            inject(f, &name, &mut start);
        }
        if !dropped {
            last_sent = Some(publish(0, &label, &start, &vel, None)?);
            // Go on from the state as published (a fault may have changed it): a copy sent
            // again on request must equal it.
            positions[k] = start;
        }
        wake_peers(&peers);
        monitor.notify();
    }

    // Reused every round: no allocation on the per-round path.
    let mut centres = Vec::with_capacity(swarms);
    let mut round_times = RoundTimes::new(final_round);
    let mut have: Vec<Option<f64>> = vec![None; peers.len()];
    let mut errors = vec![0.0; swarms];
    let mut horizon_notified = u64::MAX;
    let mut waiting_for_peers_since_resume = recovery.is_some();
    let mut resend_requests = join::ResendRequests::default();
    // This swarm's own share of the round's evaluation (its intra-swarm pairs, see
    // `Model::eval_own`), computed before waiting: the peers' states arrive meanwhile, and a
    // round of lockstep then costs the slower agent's share of the pairs with the other
    // swarms, not the slower agent's whole evaluation.
    let mut own_part = None;
    loop {
        if !done && round < final_round && integration.evaluates(round) && !cli.null_controller {
            let centre = r.model.centre(k, &positions[k]);
            own_part = Some(r.model.eval_own(k, &positions[k], centre, &mut grad));
        }
        // Wait for permission (the horizon) and for every peer's state labelled `round`.
        let waiting_since = std::time::Instant::now();
        loop {
            let clock = world.poll()?;
            if Phase::from_u32(clock.phase) == Phase::Stop {
                round_times.report(&name);
                if let Some(path) = &cli.round_times {
                    round_times.write(path)?;
                }
                return Ok(exit::OK);
            }
            for (p, got) in peers.iter().zip(have.iter_mut()) {
                if got.is_none() {
                    *got = transport::receive_label(
                        &p.sub,
                        p.index,
                        round,
                        Some(&mut positions[p.index]),
                    )?
                    .map(|h| h.error);
                }
            }
            let allowed = !done && round < final_round && round < clock.horizon;
            if allowed && have.iter().all(Option::is_some) {
                break;
            }
            if !allowed && horizon_notified != round {
                // Blocked on the horizon: make sure the monitor knows there is work.
                monitor.notify();
                horizon_notified = round;
            }
            world.wait(&inbox, &guard)?;
            // A restarted peer or monitor gets this agent's history once it connects.
            let _ = publisher.update_connections();
            if inbox.take_resend_request()
                && let Some(header) = &last_sent
            {
                send_state(header, &positions[k], &vel)?;
                wake_peers(&peers);
                monitor.notify();
            }
            // Across hosts a resumed agent's peers may have published their states of its
            // first round before it subscribed: ask them again until they are here.
            if spread && waiting_for_peers_since_resume {
                resend_requests.ask(
                    peers
                        .iter()
                        .zip(&have)
                        .filter(|(_, got)| got.is_none())
                        .map(|(p, _)| &p.notifier),
                );
            }
        }
        waiting_for_peers_since_resume = false;
        round_times.waited(waiting_since.elapsed());

        let eval = if integration.evaluates(round) && cli.null_controller {
            // No model work: velocities stay zero; T is O(n) and keeps the header meaningful.
            let c = r.model.centre(k, &positions[k]);
            Some(SwarmEval {
                centroid: c.centroid,
                t: c.t,
                s: 0.0,
                min_q: f64::INFINITY,
                min_w: f64::INFINITY,
                min_o: f64::INFINITY,
                gap_q: f64::INFINITY,
                gap_w: f64::INFINITY,
                gap_o: f64::INFINITY,
            })
        } else if integration.evaluates(round) {
            centres.clear();
            centres.extend(
                positions
                    .iter()
                    .enumerate()
                    .map(|(l, p)| r.model.centre(l, p)),
            );
            let own = own_part
                .take()
                .unwrap_or_else(|| r.model.eval_own(k, &positions[k], centres[k], &mut grad));
            let eval = r
                .model
                .finish_swarm(k, &positions, &centres, own, &mut grad);
            r.model.gradient_to_velocity(k, &grad, &mut vel);
            Some(eval)
        } else {
            None
        };
        for (p, e) in peers.iter().zip(&have) {
            errors[p.index] = e.unwrap_or(f64::NAN);
        }
        let label = integration.advance(
            round,
            eval.as_ref(),
            &positions[k],
            &mut vel,
            &mut errors,
            &mut next,
        );
        have.fill(None);
        if let (Some(publisher), Some(checkpoint)) =
            (&trial_publisher, integration.trial_checkpoint(round))
        {
            // Before the state that starts the trial: whoever finds that state finds this.
            let (header, x0, k1) = checkpoint;
            let mut sample = publisher
                .loan_slice_uninit(n)
                .map_err(|e| Failure::runtime(format!("cannot loan a trial sample: {e:?}")))?;
            *sample.user_header_mut() = header;
            sample
                .write_from_fn(|i| Individual {
                    x: x0.xs[i],
                    y: x0.ys[i],
                    vx: k1.xs[i],
                    vy: k1.ys[i],
                })
                .send()
                .map_err(|e| Failure::runtime(format!("cannot publish trial {round}: {e:?}")))?;
        }
        round += 1;
        let Some(label) = label else {
            done = true;
            monitor.notify();
            continue;
        };
        if let Some(f) = take_fault(&mut faults, &label) {
            if f.action == FaultAction::Drop {
                // The publish is lost and this agent hangs as if it never completed: the world
                // must notice the stall and have the state recomputed from shared memory.
                done = true;
                continue;
            }
            inject(f, &name, &mut next);
        }
        last_sent = Some(publish(round, &label, &next, &vel, eval.as_ref())?);
        round_times.lap();
        std::mem::swap(&mut positions[k], &mut next);
        wake_peers(&peers);
        if round.is_multiple_of(notify_every)
            || round >= world.clock.horizon
            || round == final_round
        {
            monitor.notify();
        }
    }
}

/// Whether `samples` (in the order received) hold the start of a send after another: a label
/// that does not follow the one before it.
fn burst_seen(samples: &[(StateHeader, Vec<Individual>)]) -> bool {
    samples.windows(2).any(|w| w[1].0.round <= w[0].0.round)
}

/// The header fields of a published state besides the fixed ones.
struct Label {
    step: u64,
    stage: u32,
    t: f64,
    dt: f64,
    /// T_k and S_k of the round that computed this state (NaN when it evaluated nothing).
    prev_t: f64,
    prev_s: f64,
    /// dopri5: this swarm's contribution to the trial's error norm.
    error: f64,
}

/// One swarm's integration, round by round: the reference's steppers, driven by labels.
// One value per agent process: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum Integration {
    Fixed {
        method: Integrator,
        dt: f64,
        stepper: FixedStepper,
    },
    Adaptive(Adaptive),
}

/// dopri5 in lockstep. A trial step takes seven rounds: stages 1–6 evaluate the controllers
/// at the stage positions (stage 6 at the candidate end point, whose velocity is k7 and, by
/// FSAL, the next step's k1); the seventh round, stage 0, evaluates nothing — its input
/// carries every swarm's error contribution in the headers, from which every agent (and the
/// monitor) takes the same decision with its own [`AdaptiveClock`].
struct Adaptive {
    k: usize,
    rtol: f64,
    atol: f64,
    stepper: Dopri5Stepper,
    clock: AdaptiveClock,
    /// Start time and size of the current trial.
    t0: f64,
    h: f64,
    /// No stage of this trial left the domain of L.
    in_domain: bool,
    /// This swarm's error contribution to the trial that just ended.
    own_error: f64,
}

impl Integration {
    fn new(r: &lbcs::scenario::Resolved, k: usize) -> Self {
        let time = &r.scenario.time;
        match time.integrator {
            Integrator::Dopri5 => Integration::Adaptive(Adaptive {
                k,
                rtol: time.rtol,
                atol: time.atol,
                stepper: Dopri5Stepper::new(&r.start[k]),
                clock: AdaptiveClock::new(time.dt, time.t_end, time.rtol, time.atol),
                t0: 0.0,
                h: 0.0,
                in_domain: true,
                own_error: 0.0,
            }),
            method => Integration::Fixed {
                method,
                dt: time.dt,
                stepper: FixedStepper::new(method, time.dt, &r.start[k]),
            },
        }
    }

    fn start_label(&self) -> Label {
        let dt = match self {
            Integration::Fixed { dt, .. } => *dt,
            Integration::Adaptive(_) => 0.0,
        };
        Label {
            step: 0,
            stage: 0,
            t: 0.0,
            dt,
            prev_t: f64::NAN,
            prev_s: f64::NAN,
            error: 0.0,
        }
    }

    /// Rebuilds the state of a lost predecessor from its latest published samples (as the
    /// world handed them over): the step in progress from its start (the start sample, or
    /// for dopri5 the trial's checkpoint) and the stage velocities published since. Sets this
    /// swarm's positions to the latest sample's and returns its label, the round to compute
    /// next.
    fn restore(
        &mut self,
        samples: &[(StateHeader, Vec<Individual>)],
        trials: &[(TrialHeader, Vec<Individual>)],
        own: &mut SwarmPositions,
        vel: &mut SwarmPositions,
    ) -> Result<u64, Failure> {
        let by_label: std::collections::BTreeMap<u64, &(StateHeader, Vec<Individual>)> =
            samples.iter().map(|s| (s.0.round, s)).collect();
        let (&last, _) = by_label
            .last_key_value()
            .ok_or_else(|| Failure::runtime("error: nothing to resume from"))?;
        let sample = |label: u64| {
            by_label.get(&label).copied().ok_or_else(|| {
                Failure::runtime(format!(
                    "error: cannot resume at round {last}: state {label} is no longer in shared memory"
                ))
            })
        };
        let positions = |p: &[Individual]| {
            let mut s = SwarmPositions::zeros(0);
            transport::positions_from(p, &mut s);
            s
        };
        let velocities = |p: &[Individual]| {
            let mut s = SwarmPositions::zeros(0);
            transport::velocities_from(p, &mut s);
            s
        };
        match self {
            Integration::Fixed {
                method, stepper, ..
            } => {
                let per = integrate::rounds_per_step(*method);
                let start = last - last % per;
                let x0 = positions(&sample(start)?.1);
                // The sample labelled s + 1 carries the velocity computed at stage s.
                let ks: Vec<SwarmPositions> = (start + 1..=last)
                    .map(|l| sample(l).map(|s| velocities(&s.1)))
                    .collect::<Result<_, _>>()?;
                stepper.restore(&x0, &ks.iter().collect::<Vec<_>>());
            }
            // Only the start sample: the run's first round is next, from a fresh stepper.
            Integration::Adaptive(_) if last == 0 => {}
            Integration::Adaptive(a) => {
                let per = integrate::rounds_per_step(Integrator::Dopri5);
                // The decision round that began the trial `last` belongs to.
                let begun = (last - 1) / per * per;
                let (checkpoint, start) = trials
                    .iter()
                    .find(|(h, _)| h.round == begun)
                    .ok_or_else(|| {
                        Failure::runtime(format!(
                            "error: cannot resume at round {last}: the checkpoint of trial round {begun} is no longer in shared memory"
                        ))
                    })?;
                // Stage q's velocity k_(q+1) is in the sample labelled begun + q + 1; k1 is the
                // checkpoint's.
                let mut ks = vec![velocities(start)];
                for l in begun + 2..=last {
                    ks.push(velocities(&sample(l)?.1));
                }
                let end = match last >= begun + 6 {
                    true => Some(positions(&sample(begun + 6)?.1)),
                    false => None,
                };
                a.stepper.restore(
                    &positions(start),
                    &ks.iter().collect::<Vec<_>>(),
                    end.as_ref(),
                );
                a.clock.restore(&integrate::ClockCheckpoint {
                    t: checkpoint.t,
                    h: checkpoint.h,
                    last: checkpoint.last != 0,
                    dt: checkpoint.dt,
                    fac_old: checkpoint.fac_old,
                    rejected_last: checkpoint.rejected_last != 0,
                    step: checkpoint.step,
                    accepted: checkpoint.accepted,
                    rejected: checkpoint.rejected,
                });
                a.t0 = checkpoint.t;
                a.h = checkpoint.h;
                // Each sample after the trial's first carries the evaluation of a stage.
                a.in_domain = true;
                for l in begun + 2..=last {
                    let h = &sample(l)?.0;
                    a.in_domain &= h.prev_min_q > 0.0 && h.prev_min_w > 0.0 && h.prev_min_o > 0.0;
                }
                a.own_error = if last == begun + per {
                    sample(last)?.0.error
                } else {
                    0.0
                };
            }
        }
        let latest = &sample(last)?.1;
        *own = positions(latest);
        *vel = velocities(latest);
        Ok(last)
    }

    /// dopri5, after the decision round `round` began a trial: the checkpoint to publish on
    /// `lbcs/swarm/<k>/trial` (header, start positions, k1).
    fn trial_checkpoint(
        &self,
        round: u64,
    ) -> Option<(TrialHeader, &SwarmPositions, &SwarmPositions)> {
        let Integration::Adaptive(a) = self else {
            return None;
        };
        if !round.is_multiple_of(integrate::rounds_per_step(Integrator::Dopri5)) {
            return None;
        }
        let c = a.clock.checkpoint()?;
        let header = TrialHeader {
            layout_hash: LAYOUT_HASH,
            round,
            step: c.step,
            accepted: c.accepted,
            rejected: c.rejected,
            swarm: a.k as u32,
            last: u32::from(c.last),
            rejected_last: u32::from(c.rejected_last),
            count: a.stepper.step_start().len() as u32,
            t: c.t,
            h: c.h,
            dt: c.dt,
            fac_old: c.fac_old,
        };
        Some((header, a.stepper.step_start(), a.stepper.k1()))
    }

    fn evaluates(&self, round: u64) -> bool {
        match self {
            Integration::Fixed { .. } => true,
            Integration::Adaptive(_) => {
                round == 0 || !round.is_multiple_of(integrate::rounds_per_step(Integrator::Dopri5))
            }
        }
    }

    /// Round `round`: `eval` and `vel` are this swarm's evaluation at the round's positions
    /// (when [`Integration::evaluates`]), `errors` every swarm's error contribution from the
    /// round's headers (this swarm's own entry is filled in here). Writes the next state into
    /// `next` (and the velocity to publish into `vel`) and returns its label, or None when
    /// this swarm publishes nothing more.
    fn advance(
        &mut self,
        round: u64,
        eval: Option<&SwarmEval>,
        current: &SwarmPositions,
        vel: &mut SwarmPositions,
        errors: &mut [f64],
        next: &mut SwarmPositions,
    ) -> Option<Label> {
        let (prev_t, prev_s) = eval.map_or((f64::NAN, f64::NAN), |e| (e.t, e.s));
        match self {
            Integration::Fixed {
                method,
                dt,
                stepper,
            } => {
                let stage = integrate::fixed_round_pos(*method, *dt, round).stage;
                stepper.advance(stage, vel, next);
                let at = integrate::fixed_round_pos(*method, *dt, round + 1);
                Some(Label {
                    step: at.step,
                    stage: at.stage,
                    t: at.t,
                    dt: *dt,
                    prev_t,
                    prev_s,
                    error: 0.0,
                })
            }
            Integration::Adaptive(a) => {
                let stage = (round % integrate::rounds_per_step(Integrator::Dopri5)) as u32;
                if stage == 0 {
                    if round == 0 {
                        a.stepper.advance(0, vel, 0.0, next);
                    } else {
                        errors[a.k] = a.own_error;
                        if let TrialEnd::Accepted { .. } = a.clock.end_trial(errors.iter().copied())
                        {
                            a.stepper.accept();
                        }
                        if a.clock.finished() {
                            return None;
                        }
                        vel.clone_from(a.stepper.k1());
                    }
                    // An underflow ends the run; the monitor finds it from the same headers.
                    a.h = a.clock.begin_trial().ok()?;
                    a.t0 = a.clock.t();
                    a.in_domain = true;
                    a.stepper.first_stage_positions(a.h, next);
                    return Some(a.label(1, prev_t, prev_s, 0.0));
                }
                let e = eval.expect("stages 1-6 evaluate");
                a.in_domain &= e.min_q > 0.0 && e.min_w > 0.0 && e.min_o > 0.0;
                a.stepper.advance(stage, vel, a.h, next);
                if stage < 6 {
                    return Some(a.label(stage + 1, prev_t, prev_s, 0.0));
                }
                a.own_error = integrate::swarm_trial_error(
                    a.stepper.scaled_error(a.h, a.rtol, a.atol),
                    a.in_domain,
                );
                // The trial's end: the candidate end point again, with k7 and the error.
                next.clone_from(current);
                Some(a.label(0, prev_t, prev_s, a.own_error))
            }
        }
    }
}

impl Adaptive {
    fn label(&self, stage: u32, prev_t: f64, prev_s: f64, error: f64) -> Label {
        let c = if stage == 0 {
            1.0
        } else {
            integrate::dp5::C[stage as usize]
        };
        Label {
            step: self.clock.step,
            stage,
            t: self.t0 + c * self.h,
            dt: self.h,
            prev_t,
            prev_s,
            error,
        }
    }
}

/// The fault due with the state `label`, if any: faults act on the published state of the
/// step they name (its stage-0 sample), once.
fn take_fault(faults: &mut Vec<AgentFault>, label: &Label) -> Option<AgentFault> {
    if label.stage != 0 {
        return None;
    }
    let i = faults.iter().position(|f| f.step <= label.step)?;
    Some(faults.remove(i))
}

/// Carries out an agent's own fault on the state it is about to publish (`drop` is the
/// caller's: it does not publish).
fn inject(f: AgentFault, name: &str, state: &mut SwarmPositions) {
    tracing::warn!(
        "agent `{name}`: fault `{}` at step {}",
        f.action.name(),
        f.step
    );
    match f.action {
        FaultAction::Nan => {
            if let Some(x) = state.xs.first_mut() {
                *x = f64::NAN;
            }
        }
        FaultAction::Delay => std::thread::sleep(Duration::from_millis(f.duration_ms)),
        FaultAction::Panic => panic!("fault injection: panic at step {}", f.step),
        _ => {}
    }
}

/// Wall time between successive publications (what a round costs, waits included) and the
/// part of it spent waiting for the horizon and the peers' states: the rest is the agent's
/// own work, which tells a slow CPU from a slow exchange.
struct RoundTimes {
    last: std::time::Instant,
    waited_ns: u64,
    /// (lap, wait in it), ns.
    laps: Vec<(u64, u64)>,
}

impl RoundTimes {
    fn new(rounds: u64) -> Self {
        RoundTimes {
            last: std::time::Instant::now(),
            waited_ns: 0,
            laps: Vec::with_capacity(rounds.min(1 << 22) as usize),
        }
    }

    fn waited(&mut self, d: Duration) {
        self.waited_ns += d.as_nanos() as u64;
    }

    fn lap(&mut self) {
        let now = std::time::Instant::now();
        let ns = now.duration_since(self.last).as_nanos() as u64;
        if self.laps.len() < self.laps.capacity() {
            self.laps.push((ns, self.waited_ns.min(ns)));
        }
        self.waited_ns = 0;
        self.last = now;
    }

    /// The laps in round order, one per line for `lbcs-world bench`: the lap and the part of
    /// it spent waiting, both in ns.
    fn write(&self, path: &std::path::Path) -> Result<(), Failure> {
        let text: String = self
            .laps
            .iter()
            .map(|(ns, waited)| format!("{ns} {waited}\n"))
            .collect();
        std::fs::write(path, text).map_err(|e| lbcs::error::io_failure("write", path, e))
    }

    fn report(&self, name: &str) {
        if self.laps.is_empty() {
            return;
        }
        let mut sorted: Vec<u64> = self.laps.iter().map(|&(ns, _)| ns).collect();
        sorted.sort_unstable();
        let q = |f: f64| sorted[((sorted.len() - 1) as f64 * f) as usize] / 1000;
        tracing::info!(
            "agent `{name}`: {} rounds; round time median {} µs, p99 {} µs, max {} µs",
            sorted.len(),
            q(0.5),
            q(0.99),
            q(1.0)
        );
    }
}

struct Peer {
    index: usize,
    sub: transport::StateSubscriber,
    notifier: transport::Notifier,
    _svc: transport::StateService,
    _events: transport::EventService,
}
