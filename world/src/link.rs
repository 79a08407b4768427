//! `lbcs-world link`: joins this host's iceoryx2 domain of a run to the other hosts' domains
//! with iceoryx2's own link tunnel over Zenoh (crates `iceoryx2-link-tunnel` and
//! `iceoryx2-integrations-zenoh-link-carrier`, the version of the iceoryx2 pin), so that one run
//! spans several machines and stays in lockstep.
//!
//! Before the tunnel starts, the link creates every service of the run in its domain with the
//! settings lbcs needs (history, buffers, publisher slots, from the scenario). The tunnel then
//! finds them all *local* and opens its ports with their own settings: a service the tunnel
//! had to create itself, because the other host offered it first, would get the local
//! defaults instead, which the run's processes might not accept.
//!
//! Built only with the `tunnel` cargo feature: Zenoh adds some 250 crates to the build.

use std::path::PathBuf;

use clap::Args;
use lbcs::error::CommandResult;

#[derive(Args, Debug)]
// Without the feature the command only says how to get it.
#[cfg_attr(not(feature = "tunnel"), allow(dead_code))]
pub struct LinkArgs {
    /// The run's scenario file (default: the embedded paper scenario): the link sizes the
    /// run's services from it, so give it the same scenario and flags as the world.
    scenario: Option<PathBuf>,
    /// Run id of the run to link (as given to `lbcs-world run --run-id`).
    #[arg(long)]
    run_id: String,
    /// This host's domain of the run (as given to its processes with `--domain`).
    #[arg(long)]
    domain: String,
    /// Rounds the agents may run ahead of the monitor, if the world was given `--window`.
    #[arg(long, allow_negative_numbers = true)]
    window: Option<u64>,
    /// The integrator, if the world was given `--integrator`.
    #[arg(long)]
    integrator: Option<String>,
    /// Zenoh configuration file (JSON5); `--listen` and `--connect` override its endpoints.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Zenoh endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoint of another host's link, e.g. `tcp/10.0.0.1:7447` (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Keep relaying this long after the run's stop command, in milliseconds (so that the
    /// stop reaches every host), then exit.
    #[arg(long, default_value_t = 1000)]
    linger_ms: u64,
    /// Benchmarks only: relay the services of the bench's tunnel floor instead of a run's,
    /// until SIGTERM.
    #[arg(long, hide = true)]
    bench_floor: bool,
}

#[cfg(not(feature = "tunnel"))]
pub fn link(_args: &LinkArgs) -> CommandResult {
    Err(lbcs::error::Failure::bad_input(
        "error: this lbcs-world was built without the `tunnel` feature, which `link` needs\n  fix: cargo build --release --features lbcs-world/tunnel",
    ))
}

#[cfg(feature = "tunnel")]
pub fn link(args: &LinkArgs) -> CommandResult {
    tunnel::run(args)
}

#[cfg(feature = "tunnel")]
mod tunnel {
    use std::time::{Duration, Instant};

    use iceoryx2::prelude::*;
    use iceoryx2::waitset::WaitSetRunResult;
    use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
    use iceoryx2_link::Link;
    use iceoryx2_link_tunnel::Tunnel;
    use lbcs::error::{CommandResult, Context, Failure, exit};
    use lbcs::integrate::Integrator;
    use lbcs::protocol::{Clock, Phase};
    use lbcs::scenario::{self, Overrides, Resolved, Source};
    use lbcs::transport::{self, Domain, Participant, StateQos, Svc};

    use super::LinkArgs;

    /// New services are looked for this often (a discovery lists the domain's services).
    const DISCOVERY_PERIOD: Duration = Duration::from_millis(100);
    /// The tunnel is woken by new local data and by data from the peers; this tick is the
    /// backstop for a wake-up lost between Zenoh's threads and the WaitSet, which iceoryx2's
    /// reactive carrier can lose.
    const TICK: Duration = Duration::from_millis(10);

    /// Every service of the run, created with the settings the run's processes open them with.
    struct RunServices {
        _states: Vec<transport::StateService>,
        _trials: Vec<transport::TrialService>,
        _records: Vec<transport::InputsService>,
        events: Vec<transport::EventService>,
        clock: transport::ClockService,
        _progress: transport::ProgressService,
        scenario: transport::ScenarioService,
    }

    impl RunServices {
        fn create(node: &Participant, r: &Resolved) -> Result<Self, Failure> {
            let qos = StateQos::of(r);
            let swarms = r.model.swarm_count();
            let mut states = Vec::new();
            let mut trials = Vec::new();
            let mut records = Vec::new();
            let mut events = vec![
                node.event_service(transport::names::WORLD_EVENTS)?,
                node.event_service(transport::names::MONITOR_EVENTS)?,
            ];
            for k in 0..swarms {
                states.push(node.state_service(k, qos)?);
                states.push(node.recovery_service(k, qos)?);
                records.push(node.inputs_service(k, qos)?);
                records.push(node.inputs_recovery_service(k, qos)?);
                if r.scenario.time.integrator == Integrator::Dopri5 {
                    trials.push(node.trial_service(k, qos)?);
                    trials.push(node.trial_recovery_service(k, qos)?);
                }
                events.push(node.event_service(&transport::names::agent_events(k))?);
            }
            Ok(RunServices {
                _states: states,
                _trials: trials,
                _records: records,
                events,
                clock: node.clock_service()?,
                _progress: node.progress_service()?,
                scenario: node.create_scenario_service()?,
            })
        }
    }

    fn zenoh_config(args: &LinkArgs) -> Result<zenoh::Config, Failure> {
        let mut cfg = match &args.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| {
                Failure::bad_input(format!(
                    "error: flag `--zenoh-config`: {}: {e}",
                    path.display()
                ))
            })?,
            None => zenoh::Config::default(),
        };
        let endpoints = |flag: &str, list: &[String]| {
            serde_json::to_string(list)
                .map_err(|e| Failure::bad_input(format!("error: flag `--{flag}`: {e}")))
        };
        let mut set = |key: &str, value: String, flag: &str| {
            cfg.insert_json5(key, &value).map_err(|e| {
                Failure::bad_input(format!(
                    "error: flag `--{flag}`: {value} is not a Zenoh endpoint list: {e}"
                ))
            })
        };
        if !args.listen.is_empty() {
            set(
                "listen/endpoints",
                endpoints("listen", &args.listen)?,
                "listen",
            )?;
        }
        if !args.connect.is_empty() {
            set(
                "connect/endpoints",
                endpoints("connect", &args.connect)?,
                "connect",
            )?;
        }
        if args.zenoh_config.is_none() {
            // Peers are named explicitly: no multicast scouting on the hosts' networks.
            set("mode", "\"peer\"".into(), "listen")?;
            set("scouting/multicast/enabled", "false".into(), "listen")?;
        }
        Ok(cfg)
    }

    /// The link's life: it cleans up after dead runs and in its own domain (where a link or
    /// the processes of an earlier attempt at this run may have died), relays, and clears its
    /// domain again when it ends — a host of a run spread over hosts may have no world to do
    /// it.
    pub fn run(args: &LinkArgs) -> CommandResult {
        lbcs::cli::private_files();
        transport::catch_termination_signals();
        let domain = Domain::new(&args.run_id, Some(&args.domain))?;
        let zenoh = zenoh_config(args)?;
        crate::clean::before_starting();
        transport::cleanup::clear_domain(&domain);
        let code = if args.bench_floor {
            relay_bench_floor(&domain, args, zenoh)
        } else {
            relay_run(domain.clone(), args, zenoh)
        };
        // Every port and node of this link has gone by now.
        let cleared = transport::cleanup::clear_domain(&domain);
        tracing::debug!("removed {cleared} files left in domain `{}`", args.domain);
        code
    }

    /// The bench's tunnel floor: its services, relayed until SIGTERM.
    fn relay_bench_floor(domain: &Domain, args: &LinkArgs, zenoh: zenoh::Config) -> CommandResult {
        let node = Participant::new(domain, &format!("lbcs-link-{}", args.domain))?;
        let floor = crate::floor_services::Services::create(&node)?;
        relay(domain, args, zenoh, &floor.inboxes(), || Ok(None))
    }

    /// A run's services, created with lbcs's settings and relayed until the run's stop (and
    /// `--linger-ms` more) or SIGTERM.
    fn relay_run(domain: Domain, args: &LinkArgs, zenoh: zenoh::Config) -> CommandResult {
        let overrides = Overrides {
            window: args.window,
            integrator: args.integrator.clone(),
            ..Overrides::default()
        };
        let r = scenario::load(args.scenario.as_deref(), &overrides)?;
        let domain = domain.with_swarms(r.model.swarm_count());
        let node = Participant::new(&domain, &format!("lbcs-link-{}", args.domain))?;
        let services = RunServices::create(&node, &r)?;
        let clock_sub = services
            .clock
            .subscriber_builder()
            .create()
            .or_runtime("cannot follow the clock")?;
        let scenario_sub = services
            .scenario
            .subscriber_builder()
            .create()
            .or_runtime("cannot follow the scenario")?;
        let qos = StateQos::of(&r);
        let mut stop_at: Option<Instant> = None;
        let mut checked_scenario = false;
        let inboxes: Vec<&transport::EventService> = services.events.iter().collect();
        let code = relay(&domain, args, zenoh, &inboxes, || {
            if !checked_scenario
                && let Some(sample) = scenario_sub
                    .receive()
                    .or_runtime("cannot read the scenario")?
            {
                checked_scenario = true;
                let text = String::from_utf8_lossy(sample.payload()).into_owned();
                if let Err(f) = check_same_sizes(&text, qos, &args.run_id) {
                    // Out through the orderly end of the relay: the Zenoh session closes first.
                    eprintln!("{}", f.message);
                    return Ok(Some(f.code));
                }
            }
            while let Some(c) = clock_sub.receive().or_runtime("cannot read the clock")? {
                let c: Clock = *c.payload();
                if Phase::from_u32(c.phase) == Phase::Stop && stop_at.is_none() {
                    stop_at = Some(Instant::now() + Duration::from_millis(args.linger_ms));
                }
            }
            Ok(stop_at
                .is_some_and(|t| Instant::now() >= t)
                .then_some(exit::OK))
        });
        drop(services);
        code
    }

    /// Relays the domain's `lbcs/` services over Zenoh until `after_relay` returns an exit code
    /// or a termination signal arrives (exit 130). It relays whenever one of `inboxes` is
    /// notified (a notification that goes to another host follows a sample that should go with
    /// it), whenever data arrives from a peer, and on a tick.
    fn relay(
        domain: &Domain,
        args: &LinkArgs,
        zenoh: zenoh::Config,
        inboxes: &[&transport::EventService],
        mut after_relay: impl FnMut() -> Result<Option<i32>, Failure>,
    ) -> CommandResult {
        // Made before the Zenoh session, which may take a while to open: it installs the
        // handling of SIGINT and SIGTERM that ends the loop below in order.
        let waitset = WaitSetBuilder::new()
            .create::<Svc>()
            .or_runtime("cannot create waitset")?;
        let carrier = ZenohCarrier::create(zenoh).map_err(|e| {
            Failure::runtime(format!(
                "error: cannot open the Zenoh session ({e:?})\n  fix: check the endpoints of --listen/--connect or the Zenoh config (is the port in use?)"
            ))
        })?;
        let link_node =
            Participant::new(domain, &format!("lbcs-tunnel-{}", args.domain))?.into_node();
        let mut link = Link::new(link_node, Tunnel::new(carrier, domain.config()))
            .with_filter(|name: &ServiceName| name.as_str().starts_with("lbcs/"));
        let wake = link
            .listener()
            .or_runtime("cannot create the tunnel's wake-up")?;
        let _wake_guard = waitset
            .attach_notification(&wake)
            .or_runtime("cannot attach the wake-up")?;
        let listeners = inboxes
            .iter()
            .map(|svc| {
                svc.listener_builder()
                    .create()
                    .or_runtime("cannot listen to an inbox")
            })
            .collect::<Result<Vec<_>, _>>()?;
        let _listener_guards = listeners
            .iter()
            .map(|l| {
                waitset
                    .attach_notification(l)
                    .or_runtime("cannot attach an inbox")
            })
            .collect::<Result<Vec<_>, _>>()?;
        let _tick_guard = waitset
            .attach_interval(TICK)
            .or_runtime("cannot attach the tick")?;
        eprintln!(
            "link of run {} (domain `{}`, iceoryx2 prefix {}): relaying the run's services over Zenoh",
            args.run_id,
            args.domain,
            transport::prefix_for(&args.run_id, Some(&args.domain))
        );

        let started = Instant::now();
        let mut discovered = Instant::now() - DISCOVERY_PERIOD;
        let mut propagations = 0u64;
        let code = loop {
            let result = waitset
                .wait_and_process_once(|_| CallbackProgression::Continue)
                .or_runtime("wait failed")?;
            if matches!(result, WaitSetRunResult::TerminationRequest) {
                break exit::INTERRUPTED;
            }
            let _ = wake.try_wait(|_| {});
            for l in &listeners {
                let _ = l.try_wait(|_| {});
            }
            if discovered.elapsed() >= DISCOVERY_PERIOD {
                discovered = Instant::now();
                if let Err(e) = link.discover() {
                    tracing::warn!("discovery failed: {e:?}");
                }
                // Processes of this host that died leave ports that block their successors.
                domain.cleanup_dead_nodes();
            }
            if let Err(e) = link.propagate() {
                tracing::warn!("propagation failed: {e:?}");
            }
            propagations += 1;
            if let Some(code) = after_relay()? {
                break code;
            }
        };
        tracing::info!(
            "link of run {}: {propagations} propagations in {:.1} s",
            args.run_id,
            started.elapsed().as_secs_f64()
        );
        Ok(code)
    }

    /// The services were sized from this link's scenario; the run's own must size them alike.
    fn check_same_sizes(text: &str, ours: StateQos, run_id: &str) -> Result<(), Failure> {
        let theirs = scenario::parse(
            text,
            Source::File(format!("scenario of run {run_id}")),
            &Overrides::default(),
        )
        .map(|r| StateQos::of(&r))?;
        if theirs == ours {
            return Ok(());
        }
        Err(Failure::bad_input(format!(
            "error: run `{run_id}` has {} swarms, window {} and {} rounds per step, but this link was started for {} swarms, window {} and {} rounds per step\n  fix: give `lbcs-world link` the world's scenario file and its --window/--integrator flags",
            theirs.swarms,
            theirs.window,
            theirs.rounds_per_step,
            ours.swarms,
            ours.window,
            ours.rounds_per_step
        )))
    }
}
