//! What crosses shared memory, by direction (as dora-rs's `node_to_daemon`): each module
//! holds the payloads one kind of process publishes and who reads them.
//! - [`agent_to_peers`]: an agent's state samples (`lbcs/swarm/<k>/state`), read by its peers,
//!   the monitor and the world, its record of the peer states each step used
//!   (`lbcs/swarm/<k>/inputs`, for the monitor's `inputs.csv`) and its dopri5 trial
//!   checkpoints (`lbcs/swarm/<k>/trial`);
//! - [`world_to_all`]: the world's clock (`lbcs/clock`): horizon, phase and stop;
//! - [`monitor_to_world`]: the monitor's progress (`lbcs/monitor/progress`).
//!
//! Every type is `#[repr(C)]`, `ZeroCopySend` and carries an explicit `type_name`, so other
//! processes and languages (see `examples/python`) can mirror it field by field; the
//! [`LAYOUT_HASH`] of the whole set is checked when a process joins (`docs/design.md` §6).

pub mod agent_to_peers;
pub mod monitor_to_world;
pub mod world_to_all;

use iceoryx2::prelude::ZeroCopySend;

pub use agent_to_peers::{InputsHeader, PeerInput, StateHeader, TrialHeader, positions_digest};
pub use monitor_to_world::{PROGRESS_ABORT, PROGRESS_FINISHED, PROGRESS_READY, Progress};
pub use world_to_all::{Clock, Phase, StopReason};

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
/// The description the layout hash is computed from. Change it (and the version number in it)
/// with any change to the payloads above or to what their fields mean.
const LAYOUT_DESCRIPTION: &str = "lbcs-wire-v6;\
    Individual{x:f64,y:f64,vx:f64,vy:f64};\
    StateHeader{layout_hash:u64,round:u64,step:u64,digest:u64,published_unix_ns:u64,deadline_misses:u64,swarm:u32,stage:u32,count:u32,pid:u32,t:f64,dt:f64,cx:f64,cy:f64,prev_t:f64,prev_s:f64,error:f64,prev_min_q:f64,prev_min_w:f64,prev_min_o:f64,prev_gap_q:f64,prev_gap_w:f64,prev_gap_o:f64};\
    TrialHeader{layout_hash:u64,round:u64,step:u64,accepted:u64,rejected:u64,swarm:u32,last:u32,rejected_last:u32,count:u32,t:f64,h:f64,dt:f64,fac_old:f64};\
    Clock{layout_hash:u64,seq:u64,horizon:u64,final_round:u64,started_unix_ns:u64,go_unix_ns:u64,phase:u32,stop_reason:u32,world_pid:u32,restarts:u32,faults:u32,window:u32};\
    InputsHeader{layout_hash:u64,step:u64,t:f64,swarm:u32,count:u32};\
    PeerInput{peer:u64,peer_step:u64,age_ns:u64};\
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
        assert_eq!(size_of::<StateHeader>(), 8 * 6 + 4 * 4 + 8 * 13);
        assert_eq!(size_of::<InputsHeader>(), 8 * 3 + 4 * 2);
        assert_eq!(size_of::<PeerInput>(), 8 * 3);
        assert_eq!(size_of::<TrialHeader>(), 8 * 5 + 4 * 4 + 8 * 4);
        assert_eq!(size_of::<Clock>(), 8 * 6 + 4 * 6);
        assert_eq!(size_of::<Progress>(), 8 * 7 + 4 * 2);
        assert_eq!(align_of::<StateHeader>(), 8);
    }
}
