//! A lost agent's hand-over across hosts, followed until its successor takes it.

use std::time::{Duration, Instant};

use lbcs::error::Failure;
use lbcs::protocol::StateHeader;

use crate::ports::WorldPorts;

/// A lost agent's hand-over that no successor has taken yet, in a run spread over hosts. No
/// history crosses a link, so the world sends the hand-over again, at a falling rate, until a
/// state from another process than the predecessor shows that the successor took over.
pub struct PendingHandOver {
    pub k: usize,
    /// The predecessor's pid, from its latest state (None if it published none).
    pub predecessor: Option<u32>,
    /// The latest round the predecessor had published.
    round: u64,
    /// Set when the agent runs on another host: the world cannot start its successor and
    /// waits for one until this deadline.
    pub remote_deadline: Option<Instant>,
    pub restart: u32,
    pub since: Instant,
    next_send: Instant,
    period: Duration,
}

pub enum HandOverState {
    Pending,
    /// The successor published its first state of its own.
    Taken(StateHeader),
    /// The predecessor on another host was only slow: it published again.
    CameBack(StateHeader),
    /// No successor on another host by the deadline (only a remote agent's hand-over has one).
    GaveUp,
}

/// Longest pause between two sends of a pending hand-over.
const HAND_OVER_PERIOD_MAX: Duration = Duration::from_secs(1);

impl PendingHandOver {
    pub fn new(d: &WorldPorts, k: usize, restart: u32, remote_deadline: Option<Instant>) -> Self {
        let now = Instant::now();
        PendingHandOver {
            k,
            predecessor: d.recent[k].back().map(|(h, _)| h.pid),
            round: d.recent[k].back().map_or(0, |(h, _)| h.round),
            remote_deadline,
            restart,
            since: now,
            next_send: now + lbcs::join::ANNOUNCE_PERIOD,
            period: lbcs::join::ANNOUNCE_PERIOD,
        }
    }

    /// Where the hand-over stands, from the latest state of the swarm.
    pub fn follow(&self, d: &mut WorldPorts) -> HandOverState {
        d.stash_recent(self.k);
        let latest = d.recent[self.k].back().map(|(h, _)| *h);
        match latest {
            Some(h) if Some(h.pid) != self.predecessor => HandOverState::Taken(h),
            Some(h) if self.remote_deadline.is_some() && h.round > self.round => {
                HandOverState::CameBack(h)
            }
            _ if self.remote_deadline.is_some_and(|t| Instant::now() >= t) => HandOverState::GaveUp,
            _ => HandOverState::Pending,
        }
    }

    /// Sends the hand-over again when it is due.
    pub fn resend_when_due(&mut self, d: &mut WorldPorts) -> Result<(), Failure> {
        let now = Instant::now();
        if now >= self.next_send {
            if self.remote_deadline.is_some() {
                // A successor on another host joins like any process: it needs the scenario.
                d.publish_scenario()?;
            }
            d.hand_over(self.k)?;
            self.period = (self.period * 2).min(HAND_OVER_PERIOD_MAX);
            self.next_send = now + self.period;
        }
        Ok(())
    }
}
