//! lbcs-common (imported as `lbcs`): everything the lbcs processes share. A map, from the
//! mathematics outwards to the processes (the design behind it: `docs/design.md`):
//!
//! **The numerical core** — the same code in every process, so the same bits.
//! - [`model`]: the LbCS model: L(x), the collision sets Q, W, O, the closed-form gradient and
//!   the velocity controllers, evaluated per swarm in SIMD lanes.
//! - [`clearance`]: the collision-set minima from positions alone in O(N log N), the same
//!   bits as the model's O(N²) evaluation (the monitor's own check of the agents).
//! - [`integrate`]: Euler, RK4 and dopri5 steppers, the `Integrator` choice, dopri5's step
//!   control and its one trial-end rule ([`integrate::AdaptiveClock::turn`],
//!   [`integrate::SwarmTrial`]) that the reference, the agents and the monitor all follow.
//!
//! **What a run is** — read from files and the command line, written to the run directory.
//! - [`scenario`]: the scenario file: its schema, command-line overrides, validation with
//!   diagnostics that name the field, sampled start positions and chaos faults.
//! - [`fault`]: the faults that can be injected and their one syntax.
//! - [`impairment`]: what a `[[link]]` does to the states between two agents — delay,
//!   seeded jitter and loss — and the pacing of simulated time against wall time.
//! - [`rundir`]: the run directory: its file names, the logs, `summary.json`, `meta.json`, and
//!   resuming a directory a killed monitor left.
//! - [`runs`]: the registry of runs in progress on this machine (for `lbcs-monitor watch`).
//!
//! **How the processes talk** — iceoryx2 shared memory.
//! - [`protocol`]: the payloads, by direction: [`protocol::agent_to_peers`],
//!   [`protocol::world_to_all`], [`protocol::monitor_to_world`], and the layout hash.
//! - [`transport`]: the run's domain as a value ([`transport::Domain`]), this process in it
//!   ([`transport::Participant`]), the services with their sizes, inboxes and notifiers,
//!   copying states in and out of samples, and what a domain leaves behind.
//! - [`doorbell`]: the futex doorbell page that wakes the inboxes of a run on one host.
//! - [`board`]: the state board after it, where the agents of a lockstep run on one host
//!   read their peers' states instead of subscribing to them.
//! - [`join`]: joining a run: the scenario and clock from the world, the layout check, the
//!   world's liveness, resend requests across hosts.
//!
//! **Around the processes**
//! - [`error`]: `Failure`, the exit codes and the [`error::Context`] of a failed step.
//! - [`cli`]: logging, exit codes and the checks of the names users give (run ids, domains).
//! - [`affinity`]: pinning a process to a CPU.
//! - [`split`]: the monitor's large checks shared among the CPUs, with the bits of one thread.
//! - [`trace`]: the timeline of a traced run (`trace.json`, Chrome trace events for Perfetto).

pub mod affinity;
pub mod board;
pub mod clearance;
pub mod cli;
pub mod doorbell;
pub mod error;
pub mod fault;
pub mod impairment;
pub mod integrate;
pub mod join;
pub mod model;
pub mod protocol;
pub mod rundir;
pub mod runs;
pub mod scenario;
pub mod split;
pub mod trace;
pub mod transport;
