//! The run's iceoryx2 transport, in one room: the run's domain as a value ([`Domain`]: its
//! configuration with a unique `global.prefix` per run, whether the run is spread over hosts,
//! how its inboxes are woken), this process's node in it ([`Participant`]), the services with
//! their quality-of-service settings ([`services`]), the inboxes and notifiers that wake
//! processes ([`inbox`]), the copying of states in and out of samples ([`samples`]), what a
//! domain leaves on the machine ([`leftovers`]) and the cleaner of what dead runs left
//! ([`cleanup`]). Every process opens every service through here, so all of them open it with
//! the same expectations (`docs/design.md` §6).
//!
//! Nothing here is a process-global mode: what differs between runs — spread over hosts or
//! not, doorbells or iceoryx2's events — is in the [`Domain`] a process passes to the builders.
//!
//! ```no_run
//! use lbcs::transport::{Bell, Domain, Participant, StateQos};
//! # fn main() -> Result<(), lbcs::error::Failure> {
//! let domain = Domain::new("paper-20261214T211147Z-42", None)?;
//! let me = Participant::new(&domain, "my-watcher")?;
//! let qos = StateQos { swarms: 2, window: 64, rounds_per_step: 4 };
//! let red = me.open_state_service(0, qos)?;
//! # let _ = red; Ok(()) }
//! ```

pub mod cleanup;
mod domain;
mod inbox;
pub mod leftovers;
mod owners;
mod samples;
mod services;
mod types;

pub use crate::doorbell::Bell;
pub use domain::{
    Domain, EXPIRED_CONNECTIONS, MONITOR_NODE, Participant, WORLD_NODE, Wakeups, agent_node,
    catch_termination_signals, cleanup_dead_nodes, node_alive, prefix_for,
};
pub use inbox::{Inbox, Notifier, Wake, WatchedFd};
pub use samples::{
    Labelled, drain_into, drain_records, positions_from, receive_label, receive_label_with,
    receive_next, send_copy, velocities_from, write_state,
};
pub use services::{EXTRA_SUBSCRIBERS, JOINED_EVENT, RESEND_EVENT, StateQos, TRIAL_HISTORY, names};
pub use types::{
    ClockService, EventService, InputsPublisher, InputsService, InputsSubscriber, ProgressService,
    ScenarioService, StateSample, StateSampleUninit, StateService, StateSubscriber, Svc,
    TrialPublisher, TrialService, TrialSubscriber,
};
