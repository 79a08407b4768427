//! Monitor → world: how far the monitor has logged.

use iceoryx2::prelude::ZeroCopySend;

/// Monitor → world: `lbcs/monitor/progress`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::Progress")]
pub struct Progress {
    pub layout_hash: u64,
    /// Every state label below this one is logged, for every swarm.
    pub next_round: u64,
    /// Last step logged, its time and L.
    pub step: u64,
    pub t: f64,
    pub lyapunov: f64,
    /// Smallest gap between disk edges at that step, over all pairs and obstacles.
    pub gap: f64,
    pub violations: u64,
    /// Bit set of `PROGRESS_*`.
    pub flags: u32,
    pub pid: u32,
}

/// The monitor is subscribed and ready.
pub const PROGRESS_READY: u32 = 1;
/// A violation with `on_violation = "abort"`: the world must stop the run.
pub const PROGRESS_ABORT: u32 = 2;
/// The last step is logged.
pub const PROGRESS_FINISHED: u32 = 4;
