//! Payloads that cross shared memory (DESIGN §6). Every type is `#[repr(C)]`, `ZeroCopySend`
//! and carries an explicit `type_name`, so other processes and languages (see
//! `examples/python`) can mirror it field by field.

use iceoryx2::prelude::ZeroCopySend;

/// One individual in a state sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::Individual")]
pub struct Individual {
    pub x: f64,
    pub y: f64,
    /// Controller velocity evaluated in the previous round (at the positions of the sample
    /// labelled `round − 1`); zero in the start sample.
    pub vx: f64,
    pub vy: f64,
}

/// Header of a swarm's state sample `lbcs/swarm/<k>/state`.
///
/// A sample labelled `round` holds the positions at which round `round` evaluates the
/// controllers. The agent publishes it at the end of round `round − 1`, together with what it
/// computed there (velocities, T, S, error sum).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::StateHeader")]
pub struct StateHeader {
    /// [`LAYOUT_HASH`] of the publisher.
    pub layout_hash: u64,
    /// The round whose input these positions are (the label).
    pub round: u64,
    /// Step that round belongs to.
    pub step: u64,
    /// Swarm index k.
    pub swarm: u32,
    /// Stage of that round within its step (0 = positions at the start of the step).
    pub stage: u32,
    /// Individuals in the payload.
    pub count: u32,
    /// Process id of the publisher.
    pub pid: u32,
    /// Time of these positions.
    pub t: f64,
    /// Step size of the current step.
    pub dt: f64,
    /// Centroid of these positions.
    pub cx: f64,
    pub cy: f64,
    /// T_k of the previous round's positions, and S_k computed there.
    pub prev_t: f64,
    pub prev_s: f64,
    /// dopri5, on the sample that ends a trial step (stage 0): this swarm's contribution to
    /// the step's error norm (`integrate::swarm_trial_error`); zero otherwise.
    pub error: f64,
    /// The rest of the previous round's `SwarmEval` (like `prev_t`, `prev_s`): this swarm's
    /// smallest Q, W, O and edge gaps, so the monitor logs a step in O(N) instead of
    /// re-evaluating the O(N²) model (NaN when that round evaluated nothing).
    pub prev_min_q: f64,
    pub prev_min_w: f64,
    pub prev_min_o: f64,
    pub prev_gap_q: f64,
    pub prev_gap_w: f64,
    pub prev_gap_o: f64,
}

/// Header of a dopri5 agent's trial checkpoint `lbcs/swarm/<k>/trial`: the adaptive clock
/// as it stands after the decision round `round` began a trial step. The payload holds the
/// trial's start positions (x, y) and its k1 (vx, vy), which a rejected step may need long
/// after they left the state history. A restarted agent rebuilds its trial from this and the
/// trial's state samples.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::TrialHeader")]
pub struct TrialHeader {
    pub layout_hash: u64,
    /// The decision round that began this trial (a multiple of 7).
    pub round: u64,
    /// Accepted steps, accepted and rejected trials so far.
    pub step: u64,
    pub accepted: u64,
    pub rejected: u64,
    pub swarm: u32,
    /// 1 when this trial ends the run (its size was cut to reach t_end).
    pub last: u32,
    /// 1 when the previous trial was rejected (the controller's memory).
    pub rejected_last: u32,
    pub count: u32,
    /// Start time of the trial, its size, the proposed size, and the controller's error memory.
    pub t: f64,
    pub h: f64,
    pub dt: f64,
    pub fac_old: f64,
}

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
    /// [`Phase`] as u32.
    pub phase: u32,
    /// [`StopReason`] as u32 (meaningful when `phase` is `Stop`).
    pub stop_reason: u32,
    pub world_pid: u32,
    pub restarts: u32,
    pub faults: u32,
    pub window: u32,
}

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

/// The description the layout hash is computed from. Change it (and the version number in it)
/// with any change to the payloads above or to what their fields mean.
const LAYOUT_DESCRIPTION: &str = "lbcs-wire-v4;\
    Individual{x:f64,y:f64,vx:f64,vy:f64};\
    StateHeader{layout_hash:u64,round:u64,step:u64,swarm:u32,stage:u32,count:u32,pid:u32,t:f64,dt:f64,cx:f64,cy:f64,prev_t:f64,prev_s:f64,error:f64,prev_min_q:f64,prev_min_w:f64,prev_min_o:f64,prev_gap_q:f64,prev_gap_w:f64,prev_gap_o:f64};\
    TrialHeader{layout_hash:u64,round:u64,step:u64,accepted:u64,rejected:u64,swarm:u32,last:u32,rejected_last:u32,count:u32,t:f64,h:f64,dt:f64,fac_old:f64};\
    Clock{layout_hash:u64,seq:u64,horizon:u64,final_round:u64,started_unix_ns:u64,phase:u32,stop_reason:u32,world_pid:u32,restarts:u32,faults:u32,window:u32};\
    Progress{layout_hash:u64,next_round:u64,step:u64,t:f64,lyapunov:f64,gap:f64,violations:u64,flags:u32,pid:u32};\
    iceoryx2=0.10.0";

/// FNV-1a, 64 bit.
pub const fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
}

/// Hash of the wire layout; a process whose hash differs from the world's refuses to join.
pub const LAYOUT_HASH: u64 = fnv1a(LAYOUT_DESCRIPTION.as_bytes());

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn layouts_match_their_description() {
        // The description lists every field; the sizes say nothing was added or reordered
        // without updating it.
        assert_eq!(size_of::<Individual>(), 32);
        assert_eq!(size_of::<StateHeader>(), 8 * 3 + 4 * 4 + 8 * 13);
        assert_eq!(size_of::<TrialHeader>(), 8 * 5 + 4 * 4 + 8 * 4);
        assert_eq!(size_of::<Clock>(), 8 * 5 + 4 * 6);
        assert_eq!(size_of::<Progress>(), 8 * 7 + 4 * 2);
        assert_eq!(align_of::<StateHeader>(), 8);
    }
}
