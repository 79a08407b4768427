//! Joining a run as an agent or a monitor: find the run's domain, read the resolved scenario
//! the world published, check the wire layout, and follow the world's clock.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeWaitFailure;
use iceoryx2::prelude::*;

use crate::error::{Failure, exit};
use crate::ipc::{self, Svc, Wake};
use crate::scenario::{self, Overrides, Resolved, Source};
use crate::wire::{Clock, LAYOUT_HASH, Phase};

/// How often a waiting process looks whether the world is still alive.
pub const LIVENESS_PERIOD: Duration = Duration::from_millis(250);

/// A process's view of the world: the clock subscription and the world's inbox.
pub struct WorldLink {
    pub cfg: Config,
    pub run_id: String,
    clock_sub: iceoryx2::port::subscriber::Subscriber<Svc, Clock, ()>,
    world_notifier: iceoryx2::port::notifier::Notifier<Svc>,
    /// Latest clock sample seen.
    pub clock: Clock,
    _clock_service: ipc::ClockService,
    _world_events: ipc::EventService,
}

impl std::fmt::Debug for WorldLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldLink")
            .field("run_id", &self.run_id)
            .field("clock", &self.clock)
            .finish()
    }
}

/// Opens the run `run_id`, waits (up to `timeout`) for the scenario and the first clock sample,
/// and checks the layout hash (`layout_hash` replaces ours, for tests of the refusal).
pub fn join(
    node: &Node<Svc>,
    cfg: &Config,
    run_id: &str,
    timeout: Duration,
    layout_hash: Option<u64>,
) -> Result<(WorldLink, Resolved), Failure> {
    let deadline = Instant::now() + timeout;
    let no_run = || {
        Failure::runtime(format!(
            "error: no run `{run_id}` answered within {} ms\n  fix: start it with `lbcs-world run --run-id {run_id} --no-spawn`, or check the run id",
            timeout.as_millis()
        ))
    };
    // The world creates every service; opening (not creating) tells a missing run apart.
    let scenario_service = loop {
        match ipc::open_scenario_service(node) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => {
                if let Err(NodeWaitFailure::TerminationRequest) =
                    node.wait(Duration::from_millis(20))
                {
                    return Err(Failure {
                        code: exit::INTERRUPTED,
                        message: "interrupted while joining".into(),
                    });
                }
            }
            Err(_) => return Err(no_run()),
        }
    };
    let scenario_sub = scenario_service
        .subscriber_builder()
        .create()
        .map_err(|e| Failure::runtime(format!("cannot subscribe to the scenario: {e:?}")))?;
    let clock_service = ipc::clock_service(node)?;
    let clock_sub = clock_service
        .subscriber_builder()
        .create()
        .map_err(|e| Failure::runtime(format!("cannot subscribe to the clock: {e:?}")))?;
    let world_events = ipc::event_service(node, ipc::names::WORLD_EVENTS)?;
    let world_notifier = ipc::notifier(&world_events)?;

    // History reaches a new subscriber when the publisher next updates its connections; the
    // world does so whenever it is notified while processes join.
    let mut text: Option<String> = None;
    let mut clock: Option<Clock> = None;
    loop {
        let _ = world_notifier.notify();
        if text.is_none()
            && let Some(s) = scenario_sub
                .receive()
                .map_err(|e| Failure::runtime(format!("cannot read the scenario: {e:?}")))?
        {
            text = Some(String::from_utf8_lossy(s.payload()).into_owned());
        }
        while let Some(c) = clock_sub
            .receive()
            .map_err(|e| Failure::runtime(format!("cannot read the clock: {e:?}")))?
        {
            clock = Some(*c.payload());
        }
        if let (Some(_), Some(_)) = (&text, &clock) {
            break;
        }
        if Instant::now() >= deadline {
            return Err(no_run());
        }
        if let Err(NodeWaitFailure::TerminationRequest) = node.wait(Duration::from_millis(10)) {
            return Err(Failure {
                code: exit::INTERRUPTED,
                message: "interrupted while joining".into(),
            });
        }
    }
    let (text, clock) = (text.unwrap_or_default(), clock.unwrap_or_default());
    let ours = layout_hash.unwrap_or(LAYOUT_HASH);
    if clock.layout_hash != ours {
        return Err(Failure::bad_input(format!(
            "error: run `{run_id}` uses wire layout {:016x} but this binary speaks {ours:016x}\n  fix: use lbcs-world, lbcs-agent and lbcs-monitor from the same build (lbcs {})",
            clock.layout_hash,
            env!("CARGO_PKG_VERSION")
        )));
    }
    let resolved = scenario::parse(
        &text,
        Source::File(format!("scenario of run {run_id}")),
        &Overrides::default(),
    )?;
    Ok((
        WorldLink {
            cfg: cfg.clone(),
            run_id: run_id.to_string(),
            clock_sub,
            world_notifier,
            clock,
            _clock_service: clock_service,
            _world_events: world_events,
        },
        resolved,
    ))
}

impl WorldLink {
    /// Reads every pending clock sample; returns the latest clock.
    pub fn poll(&mut self) -> Result<Clock, Failure> {
        while let Some(c) = self
            .clock_sub
            .receive()
            .map_err(|e| Failure::runtime(format!("cannot read the clock: {e:?}")))?
        {
            self.clock = *c.payload();
        }
        Ok(self.clock)
    }

    pub fn phase(&self) -> Phase {
        Phase::from_u32(self.clock.phase)
    }

    pub fn notify_world(&self) {
        let _ = self.world_notifier.notify();
    }

    /// Handles a wait's outcome shared by agents and the monitor: a timeout is the moment to
    /// check that the world still exists.
    pub fn check_wake(&self, wake: Wake) -> Result<(), Failure> {
        match wake {
            Wake::Terminate => Err(Failure {
                code: exit::INTERRUPTED,
                message: "terminated by signal".into(),
            }),
            Wake::Timeout if !ipc::node_alive(&self.cfg, ipc::WORLD_NODE) => {
                Err(Failure::runtime(format!(
                    "error: the world of run `{}` is gone; stopping",
                    self.run_id
                )))
            }
            _ => Ok(()),
        }
    }
}
