//! World → everyone: the clock of a run.

use iceoryx2::prelude::ZeroCopySend;

/// World → everyone: `lbcs/clock`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::Clock")]
pub struct Clock {
    pub layout_hash: u64,
    /// Increases with every publication.
    pub seq: u64,
    /// Highest state label the agents may publish (they compute round r only if r + 1 ≤ it).
    pub horizon: u64,
    /// Label of the last state of the run (the positions of the last step).
    pub final_round: u64,
    /// Unix time the world started the run, in nanoseconds.
    pub started_unix_ns: u64,
    /// Unix time of the go, in nanoseconds (0 before it): simulated time 0 of a paced run.
    pub go_unix_ns: u64,
    /// [`Phase`] as u32.
    pub phase: u32,
    /// [`StopReason`] as u32 (meaningful when `phase` is `Stop`).
    pub stop_reason: u32,
    pub world_pid: u32,
    pub restarts: u32,
    pub faults: u32,
    pub window: u32,
}
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Services exist; processes are joining.
    Joining = 0,
    /// Everyone is connected: agents publish their start state and compute up to the horizon.
    Running = 1,
    /// Everyone stops; the monitor writes the summary.
    Stop = 2,
}

impl Phase {
    pub fn from_u32(v: u32) -> Phase {
        match v {
            0 => Phase::Joining,
            1 => Phase::Running,
            _ => Phase::Stop,
        }
    }
}

#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    Finished = 0,
    Aborted = 1,
    Faulted = 2,
    Interrupted = 3,
}

impl StopReason {
    pub fn from_u32(v: u32) -> StopReason {
        match v {
            0 => StopReason::Finished,
            1 => StopReason::Aborted,
            2 => StopReason::Faulted,
            _ => StopReason::Interrupted,
        }
    }
}
