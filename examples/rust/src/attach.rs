//! Everything this watcher takes from lbcs, in one place: finding a run, joining its iceoryx2
//! domain read-only, subscribing to the swarms' state services, and following the world's
//! clock. The rest of the example only sees the plain values defined here.
//!
//! The services and what their samples carry are described in `docs/design.md` §6.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeWaitFailure;
use lbcs::error::{Context, Failure};
use lbcs::protocol::{Phase, StopReason};
use lbcs::transport::{self, Participant, StateQos};

/// How often to look whether the run's world still exists (a look lists the domain's nodes).
const LIVENESS_PERIOD: Duration = Duration::from_millis(250);

/// A run in progress on this machine, as the world records it in the run registry.
#[derive(Debug, Clone)]
pub struct RunInProgress {
    pub run_id: String,
    pub out: PathBuf,
}

/// The runs in progress on this machine (what `lbcs-monitor watch` lists).
pub fn runs_in_progress() -> Vec<RunInProgress> {
    lbcs::runs::list()
        .into_iter()
        .map(|r| RunInProgress {
            run_id: r.run_id,
            out: r.out,
        })
        .collect()
}

/// One state sample at the start of a step (stage 0): where the swarm is at that step.
#[derive(Debug, Clone, Copy)]
pub struct StepStart {
    /// The round label of the sample: the round that evaluates the controllers here.
    pub round: u64,
    pub step: u64,
    pub t: f64,
    /// The swarm's centroid, as its agent computed it from these positions.
    pub cx: f64,
    pub cy: f64,
    pub individuals: usize,
    /// The last state of the run (the positions of its last step).
    pub last: bool,
}

/// Where the run stands, as the world's clock says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStatus {
    Running,
    /// The world sent its stop command; every state of the run was published before it.
    Stopped(&'static str),
    /// The world's process is gone without a stop command.
    Gone,
}

/// A read-only attachment to one run. Fields drop in order: ports before the node.
pub struct Run {
    pub swarm_names: Vec<String>,
    states: Vec<transport::StateSubscriber>,
    _services: Vec<transport::StateService>,
    world: lbcs::join::WorldLink,
    liveness_checked: Instant,
    node: Participant,
}

impl Run {
    /// Joins run `run_id` (waiting up to `timeout` for it to appear), reads its resolved
    /// scenario from the world, checks the wire layout, and subscribes to every swarm's state.
    pub fn attach(run_id: &str, timeout: Duration) -> Result<Run, Failure> {
        // The run's domain (iceoryx2's defaults with the run's own prefix) and a node in it.
        let mut node = Participant::start(
            run_id,
            None,
            &format!("lbcs-example-watch-{}", std::process::id()),
        )?;
        let (world, resolved) = lbcs::join::join(&mut node, timeout, None)?;
        // Open (never create) each state service with the run's own sizes; a subscriber with
        // the largest buffer the service allows loses the fewest samples when it falls behind.
        let qos = StateQos::of(&resolved);
        let mut services = Vec::new();
        let mut states = Vec::new();
        for k in 0..resolved.model.swarm_count() {
            let service = node.open_state_service(k, qos)?;
            states.push(
                service
                    .subscriber_builder()
                    .buffer_size(qos.history())
                    .create()
                    .or_runtime_with(|| format!("cannot subscribe to swarm {k}"))?,
            );
            services.push(service);
        }
        Ok(Run {
            swarm_names: resolved
                .scenario
                .swarm
                .iter()
                .map(|s| s.name.clone())
                .collect(),
            states,
            _services: services,
            world,
            liveness_checked: Instant::now(),
            node,
        })
    }

    /// Hands every queued step start of swarm `k` to `each`, oldest first; the samples of
    /// the other stages are read and dropped. Each sample goes back to shared memory at once:
    /// a subscriber may borrow only two at a time.
    pub fn step_starts(&self, k: usize, mut each: impl FnMut(StepStart)) -> Result<(), Failure> {
        while let Some(sample) = self.states[k]
            .receive()
            .or_runtime_with(|| format!("cannot read swarm {k}"))?
        {
            let h = sample.user_header();
            if h.stage == 0 {
                each(StepStart {
                    round: h.round,
                    step: h.step,
                    t: h.t,
                    cx: h.cx,
                    cy: h.cy,
                    individuals: sample.payload().len(),
                    last: h.round == self.world.clock.final_round,
                });
            }
        }
        Ok(())
    }

    /// The run's status from the latest clock; whether the world lives is looked at every
    /// [`LIVENESS_PERIOD`].
    pub fn status(&mut self) -> Result<RunStatus, Failure> {
        let clock = self.world.poll()?;
        if Phase::from_u32(clock.phase) == Phase::Stop {
            return Ok(RunStatus::Stopped(
                match StopReason::from_u32(clock.stop_reason) {
                    StopReason::Finished => "finished",
                    StopReason::Aborted => "was aborted on a violation",
                    StopReason::Faulted => "stopped after a fault",
                    StopReason::Interrupted => "was interrupted",
                },
            ));
        }
        if self.liveness_checked.elapsed() >= LIVENESS_PERIOD {
            self.liveness_checked = Instant::now();
            if !self.node.domain().node_alive(transport::WORLD_NODE) {
                return Ok(RunStatus::Gone);
            }
        }
        Ok(RunStatus::Running)
    }

    /// Sleeps for `period`; false when SIGINT or SIGTERM asks this process to end. The state
    /// services wake only the run's own processes, so an outside watcher polls.
    pub fn nap(&self, period: Duration) -> bool {
        !matches!(
            self.node.node().wait(period),
            Err(NodeWaitFailure::TerminationRequest)
        )
    }
}
