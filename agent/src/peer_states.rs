//! What an agent has of its peers, as its links deliver them (`[[link]]`: delay, seeded
//! jitter and loss), and what each step was computed with (`inputs.csv`).
//!
//! - In `lockstep` a round's peer states are read as soon as they are published (they are
//!   needed anyway), but the round counts them in only once each has been on its link for
//!   its delay: a delay slows the run and changes no bit.
//! - In `latest` an agent never waits for a peer's step: every state that comes is kept until
//!   its link delivers it (or drops it), and at the start of each step the newest delivered
//!   state of each peer becomes the one the step holds over all its stages. Only before its
//!   first step (at the start, or as a successor of a lost agent) does it wait to have heard
//!   from every peer once — and that first state is never lost, or two agents that lost each
//!   other's start would wait for each other forever.
//!
//! A state in transit is copied out of shared memory into a buffer of this agent's own; the
//! buffers are reused, and there are only ever as many as states in flight at once.

use lbcs::error::Failure;
use lbcs::impairment::Links;
use lbcs::model::SwarmPositions;
use lbcs::protocol::PeerInput;
use lbcs::transport;

use crate::ports::Peer;

/// A peer's state on its way over the link.
struct InTransit {
    step: u64,
    published_ns: u64,
    /// When the link delivers it (Unix ns).
    arrives_ns: u64,
    positions: SwarmPositions,
}

/// The state of a peer a step holds.
#[derive(Clone, Copy)]
struct Held {
    step: u64,
    published_ns: u64,
}

/// One peer as this agent sees it.
struct PeerView {
    index: usize,
    in_transit: Vec<InTransit>,
    /// Buffers of states delivered or superseded, for the next ones to arrive.
    spare: Vec<SwarmPositions>,
    held: Option<Held>,
}

/// Every peer's states as the links deliver them, and the record of what a step used.
pub struct PeerStates {
    me: usize,
    links: Links,
    peers: Vec<PeerView>,
    /// What the last step began with, one entry per peer (published with the step's state).
    record: Vec<PeerInput>,
}

impl PeerStates {
    pub fn new(links: Links, me: usize, peers: &[Peer]) -> Self {
        PeerStates {
            me,
            links,
            peers: peers
                .iter()
                .map(|p| PeerView {
                    index: p.index,
                    in_transit: Vec::new(),
                    spare: Vec::new(),
                    held: None,
                })
                .collect(),
            record: peers
                .iter()
                .map(|p| PeerInput {
                    peer: p.index as u64,
                    ..PeerInput::default()
                })
                .collect(),
        }
    }

    /// When the state labelled `label` of `peer`, published at `published_ns`, is delivered
    /// here in lockstep, whose links lose nothing (see [`Links::delivery`]).
    pub fn delivery(&self, peer: usize, label: u64, published_ns: u64) -> u64 {
        let delivered = self
            .links
            .delivery((peer, self.me), label, published_ns, true);
        delivered.unwrap_or(published_ns)
    }

    /// `latest`: takes every state that has come from the peers into transit (or drops it,
    /// as its link says).
    pub fn receive(&mut self, subscribers: &[Peer]) -> Result<(), Failure> {
        for (view, p) in self.peers.iter_mut().zip(subscribers) {
            let sub = p.subscriber()?;
            loop {
                let mut got = None;
                let spare = &mut view.spare;
                let header = transport::receive_next(sub, p.index, |h, payload| {
                    let mut positions = spare
                        .pop()
                        .unwrap_or_else(|| SwarmPositions::zeros(h.count as usize));
                    transport::positions_from(payload, &mut positions);
                    got = Some(positions);
                })?;
                let (Some(h), Some(positions)) = (header, got) else {
                    break;
                };
                let heard = view.held.is_some() || !view.in_transit.is_empty();
                let link = (p.index, self.me);
                let delivery = self
                    .links
                    .delivery(link, h.step, h.published_unix_ns, !heard);
                let Some(arrives_ns) = delivery else {
                    view.spare.push(positions);
                    continue;
                };
                view.in_transit.push(InTransit {
                    step: h.step,
                    published_ns: h.published_unix_ns,
                    arrives_ns,
                    positions,
                });
            }
        }
        Ok(())
    }

    /// `latest`, at a step's start: the newest delivered state of each peer becomes the held
    /// one (its positions into `positions`); true once every peer has one.
    pub fn take_delivered(&mut self, now_ns: u64, positions: &mut [SwarmPositions]) -> bool {
        for view in &mut self.peers {
            let newest = view
                .in_transit
                .iter()
                .enumerate()
                .filter(|(_, s)| s.arrives_ns <= now_ns)
                .filter(|(_, s)| view.held.is_none_or(|h| s.step > h.step))
                .max_by_key(|(_, s)| s.step)
                .map(|(i, _)| i);
            if let Some(i) = newest {
                let s = view.in_transit.swap_remove(i);
                view.held = Some(Held {
                    step: s.step,
                    published_ns: s.published_ns,
                });
                let old = std::mem::replace(&mut positions[view.index], s.positions);
                view.spare.push(old);
            }
            // Delivered but older than the held state: superseded.
            let held = view.held;
            let mut i = 0;
            while i < view.in_transit.len() {
                let s = &view.in_transit[i];
                if s.arrives_ns <= now_ns && held.is_some_and(|h| s.step <= h.step) {
                    let s = view.in_transit.swap_remove(i);
                    view.spare.push(s.positions);
                } else {
                    i += 1;
                }
            }
        }
        self.peers.iter().all(|v| v.held.is_some())
    }

    /// `latest`: when the next state in transit is delivered (Unix ns), if any is.
    pub fn next_arrival(&self) -> Option<u64> {
        self.peers
            .iter()
            .flat_map(|v| v.in_transit.iter().map(|s| s.arrives_ns))
            .min()
    }

    /// Records the held states as what the step beginning at `now_ns` uses.
    pub fn record_held(&mut self, now_ns: u64) {
        for (r, view) in self.record.iter_mut().zip(&self.peers) {
            if let Some(h) = view.held {
                r.peer_step = h.step;
                r.age_ns = now_ns.saturating_sub(h.published_ns);
            }
        }
    }

    /// Records a lockstep step: every peer's state of `step`, published at `published_ns`.
    pub fn record_round(
        &mut self,
        step: u64,
        published_ns: impl Iterator<Item = u64>,
        now_ns: u64,
    ) {
        for (r, p) in self.record.iter_mut().zip(published_ns) {
            r.peer_step = step;
            r.age_ns = now_ns.saturating_sub(p);
        }
    }

    /// What the last recorded step used, one entry per peer.
    pub fn record(&self) -> &[PeerInput] {
        &self.record
    }
}
