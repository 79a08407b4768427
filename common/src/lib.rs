//! lbcs-common: everything the lbcs processes share — the LbCS model and its gradient
//! ([`model`]), scenarios ([`scenario`]), integrators ([`integrate`]), the run directory
//! ([`rundir`]), and the errors and exit codes ([`error`]).

pub mod affinity;
pub mod cli;
pub mod doorbell;
pub mod error;
pub mod fault;
pub mod integrate;
pub mod join;
pub mod model;
pub mod protocol;
pub mod rundir;
pub mod runs;
pub mod scenario;
pub mod transport;
