//! Agent → peers, monitor and world: an agent's state samples and its trial checkpoints.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector2;

use crate::model::{SwarmEval, SwarmPositions};

/// Header of a swarm's state sample `lbcs/swarm/<k>/state`.
///
/// A sample labelled `round` holds the positions at which round `round` evaluates the
/// controllers. The agent publishes it at the end of round `round − 1`, together with what it
/// computed there (velocities, T, S, error sum).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::StateHeader")]
pub struct StateHeader {
    /// [`LAYOUT_HASH`](super::LAYOUT_HASH) of the publisher.
    pub layout_hash: u64,
    /// The round whose input these positions are (the label).
    pub round: u64,
    /// Step that round belongs to.
    pub step: u64,
    /// [`positions_digest`] of the positions as the publisher holds them, so that the
    /// monitor can tell a sample changed on its way (a flipped bit) from the publisher's
    /// state.
    pub digest: u64,
    /// Wall time of the publication, Unix ns: a receiver's link delay counts from it, and
    /// the age of a state an agent computed with is measured against it.
    pub published_unix_ns: u64,
    /// Steps this swarm's agents have finished after their deadline so far (`time.rate`).
    pub deadline_misses: u64,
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

/// Header of an agent's record of what it computed a step with, `lbcs/swarm/<k>/inputs`:
/// one [`PeerInput`] per peer, published just before the state that step produced (so a
/// reader that has the state has its inputs).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("lbcs::InputsHeader")]
pub struct InputsHeader {
    pub layout_hash: u64,
    /// The step computed (from its start state to the next one), and its start time.
    pub step: u64,
    pub t: f64,
    pub swarm: u32,
    /// Peers in the payload.
    pub count: u32,
}

/// One peer's state that a step was computed with.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lbcs::PeerInput")]
pub struct PeerInput {
    /// The peer's swarm index.
    pub peer: u64,
    /// The step label of the peer's state (its positions at that step's start).
    pub peer_step: u64,
    /// How long before the step's computation began the peer published it (wall ns).
    pub age_ns: u64,
}

/// A 64-bit digest of a swarm's positions (their bits, x then y, per individual): FNV-1a
/// over the words, which any change of one bit changes.
pub fn positions_digest(pos: &SwarmPositions) -> u64 {
    pos.xs
        .iter()
        .zip(&pos.ys)
        .fold(0xcbf2_9ce4_8422_2325, |h, (x, y)| {
            let h = (h ^ x.to_bits()).wrapping_mul(0x0000_0100_0000_01b3);
            (h ^ y.to_bits()).wrapping_mul(0x0000_0100_0000_01b3)
        })
}

impl StateHeader {
    /// Carries the previous round's collision-set minima and edge gaps of `eval` (NaN for all
    /// six when that round evaluated nothing). T and S travel in `prev_t`, `prev_s`.
    pub fn carry_sets(&mut self, eval: Option<&SwarmEval>) {
        let sets = eval.map_or([f64::NAN; 6], |e| {
            [e.min_q, e.min_w, e.min_o, e.gap_q, e.gap_w, e.gap_o]
        });
        [
            self.prev_min_q,
            self.prev_min_w,
            self.prev_min_o,
            self.prev_gap_q,
            self.prev_gap_w,
            self.prev_gap_o,
        ] = sets;
    }

    /// The previous round's evaluation of this swarm as the header carries it, at the
    /// positions whose centroid is `centroid` (the header carries no gradient).
    pub fn previous_eval(&self, centroid: Vector2<f64>) -> SwarmEval {
        SwarmEval {
            centroid,
            t: self.prev_t,
            s: self.prev_s,
            min_q: self.prev_min_q,
            min_w: self.prev_min_w,
            min_o: self.prev_min_o,
            gap_q: self.prev_gap_q,
            gap_w: self.prev_gap_w,
            gap_o: self.prev_gap_o,
        }
    }
}
