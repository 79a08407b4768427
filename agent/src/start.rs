//! An agent's start: it tells the world it has its ports and waits for the go (every process
//! of the run is connected); a first agent (no hand-over) then publishes its start state.

use iceoryx2::waitset::WaitSetGuard;
use lbcs::error::Failure;
use lbcs::join::{self, WorldLink};
use lbcs::model::SwarmPositions;
use lbcs::protocol::{Clock, Phase};
use lbcs::scenario::Resolved;
use lbcs::transport::Svc;

use crate::faults::{Fate, Faults};
use crate::host::Host;
use crate::integration::Integration;
use crate::ports::{Outgoing, Ports};
use crate::rounds::Standing;

/// What the world said after the agent joined.
pub enum Go {
    /// The run is under way, with this clock.
    Running(Clock),
    /// The run stopped before it started.
    Stopped,
}

/// Announces this agent's ports to the world and waits for its go.
pub async fn await_go(
    world: &mut WorldLink,
    ports: &Ports,
    guard: &WaitSetGuard<'_, '_, Svc>,
    host: &Host,
    run_id: &str,
) -> Result<Go, Failure> {
    world.notify_world();
    let mut announced = std::time::Instant::now();
    if ports.spread {
        world.announce(ports.k);
    }
    tracing::info!(
        "agent `{}` ({} individuals) joined run {run_id}",
        ports.name,
        ports.n
    );
    loop {
        let clock = world.poll()?;
        match Phase::from_u32(clock.phase) {
            Phase::Running => return Ok(Go::Running(world.clock)),
            Phase::Stop => return Ok(Go::Stopped),
            Phase::Joining => {}
        }
        host.wait(world, &ports.inbox, guard).await?;
        if ports.spread && announced.elapsed() >= join::ANNOUNCE_PERIOD {
            world.announce(ports.k);
            announced = std::time::Instant::now();
        }
    }
}

/// A first agent's start: publishes the scenario's start state of its swarm (a fault of step
/// 0 may change or drop it).
pub fn publish_start_state(
    r: &Resolved,
    ports: &Ports,
    faults: &mut Faults,
) -> Result<Standing, Failure> {
    let k = ports.k;
    let integration = Integration::new(r, k);
    let mut positions: Vec<SwarmPositions> = r.start.clone();
    let vel = SwarmPositions::zeros(ports.n);
    let label = integration.start_label();
    let mut start = r.start[k].clone();
    let mut done = false;
    let mut last_sent = None;
    match faults.on_start_state(&label, &mut start) {
        // See the round loop: a dropped publish hangs the agent.
        Fate::Drop => done = true,
        Fate::Publish(tamper) => {
            last_sent = Some(
                ports
                    .publish_state(
                        &r.model,
                        0,
                        &label,
                        Outgoing {
                            pos: &start,
                            vel: &vel,
                            eval: None,
                            tamper,
                            deadline_misses: 0,
                        },
                    )?
                    .header,
            );
            // Go on from the state as published (a fault may have changed it): a copy sent
            // again on request must equal it.
            positions[k] = start;
        }
    }
    ports.wake_peers();
    ports.wake_monitor();
    Ok(Standing {
        integration,
        positions,
        vel,
        round: 0,
        last_sent,
        done,
    })
}
