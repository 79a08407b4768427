//! States in and out of shared-memory samples: publishing a copy, draining a subscriber
//! into a ring, reading the sample of one label, and the copy loops between a state's payload
//! and the model's columns.

use iceoryx2::prelude::*;

use super::types::{StateSample, StateSampleUninit, StateSubscriber, Svc};
use crate::error::{Context, Failure};
use crate::model::SwarmPositions;
use crate::protocol::{Individual, InputsHeader, PeerInput, StateHeader, TrialHeader};

/// Publishes a copy of a sample taken from shared memory earlier (history handed over to a
/// successor, a state published again) or made whole beforehand (an agent's record of a
/// step); `what` names it in errors.
pub fn send_copy<T, H>(
    publisher: &iceoryx2::port::publisher::Publisher<Svc, [T], H>,
    header: &H,
    payload: &[T],
    what: &str,
) -> Result<(), Failure>
where
    T: std::fmt::Debug + ZeroCopySend + Copy,
    H: std::fmt::Debug + ZeroCopySend + Copy + Default,
{
    let sample = publisher
        .loan_slice_uninit(payload.len())
        .or_runtime_with(|| format!("cannot loan a sample for {what}"))?;
    let mut sample = sample.write_from_slice(payload);
    *sample.user_header_mut() = *header;
    sample
        .send()
        .or_runtime_with(|| format!("cannot publish {what}"))?;
    Ok(())
}

/// Moves the records `sub` holds into `ring`, which keeps the latest `capacity` steps: a
/// record of a step already there replaces it (a successor recomputed that step), one of an
/// earlier step is left out (a record published again).
pub fn drain_records(
    sub: &iceoryx2::port::subscriber::Subscriber<Svc, [PeerInput], InputsHeader>,
    ring: &mut std::collections::VecDeque<(InputsHeader, Vec<PeerInput>)>,
    capacity: usize,
) {
    while let Ok(Some(s)) = sub.receive() {
        let record = (*s.user_header(), s.payload().to_vec());
        match ring.back().map(|(h, _)| h.step) {
            Some(last) if last > record.0.step => continue,
            Some(last) if last == record.0.step => {
                ring.pop_back();
            }
            _ => {}
        }
        if ring.len() == capacity {
            ring.pop_front();
        }
        ring.push_back(record);
    }
}

/// A sample header that carries the round it is labelled with.
pub trait Labelled {
    fn round(&self) -> u64;
}

impl Labelled for StateHeader {
    fn round(&self) -> u64 {
        self.round
    }
}

impl Labelled for TrialHeader {
    fn round(&self) -> u64 {
        self.round
    }
}

/// Moves what `sub` holds into `ring`, which keeps the latest `capacity` samples (header and
/// a copy of the payload). A sample labelled no later than the ring's latest is a copy sent
/// again (see [`RESEND_EVENT`]) and is left out: copies must not push out older samples.
pub fn drain_into<H: std::fmt::Debug + ZeroCopySend + Copy + Labelled>(
    sub: &iceoryx2::port::subscriber::Subscriber<Svc, [Individual], H>,
    ring: &mut std::collections::VecDeque<(H, Vec<Individual>)>,
    capacity: usize,
) {
    while let Ok(Some(s)) = sub.receive() {
        if ring
            .back()
            .is_some_and(|(h, _)| h.round() >= s.user_header().round())
        {
            continue;
        }
        if ring.len() == capacity {
            ring.pop_front();
        }
        ring.push_back((*s.user_header(), s.payload().to_vec()));
    }
}

/// Reads swarm k's samples up to the one labelled `label`, copying its positions into `into`
/// when given. Older samples (history) are skipped; later ones stay queued in shared memory for
/// the next call. Returns None while the sample has not arrived, else its header; a later label first means a
/// sample was lost, which the protocol's buffer sizes rule out.
pub fn receive_label(
    sub: &StateSubscriber,
    k: usize,
    label: u64,
    into: Option<&mut SwarmPositions>,
) -> Result<Option<StateHeader>, Failure> {
    receive_label_with(sub, k, label, |_, payload| {
        if let Some(into) = into {
            positions_from(payload, into);
        }
    })
}

/// Writes positions and velocities into a loaned state sample, interleaved, in one pass over
/// plain slices (an indexed closure left the loop scalar and bounds-checked).
pub fn write_state(
    mut sample: StateSampleUninit,
    pos: &SwarmPositions,
    vel: &SwarmPositions,
) -> Result<StateSample, Failure> {
    let out = sample.payload_mut();
    let n = out.len();
    if [pos.xs.len(), pos.ys.len(), vel.xs.len(), vel.ys.len()] != [n; 4] {
        return Err(Failure::runtime(format!(
            "a state of {n} individuals cannot take {} positions and {} velocities",
            pos.xs.len(),
            vel.xs.len()
        )));
    }
    let inputs = pos.xs.iter().zip(&pos.ys).zip(&vel.xs).zip(&vel.ys);
    let base = out.as_ptr();
    for (i, (o, (((&x, &y), &vx), &vy))) in out.iter_mut().zip(inputs).enumerate() {
        if i % PER_LINE == 0 && i + PREFETCH_AHEAD < n {
            // SAFETY: the index is inside the payload.
            prefetch::<FOR_WRITE>(unsafe { base.add(i + PREFETCH_AHEAD) }.cast());
        }
        o.write(Individual { x, y, vx, vy });
    }
    // SAFETY: the loop wrote every one of the n elements: all four inputs have n.
    Ok(unsafe { sample.assume_init() })
}

/// How far ahead of the copy loops the cache lines of a state are asked for: 256 individuals,
/// 8 KiB. A state the size of the cache is written into lines that the peer read last, and
/// each store must first take its line back; with the hardware alone those requests wait in
/// the store buffer and restart at every 4 KiB page. Asked for this far ahead, the bare
/// round at 65,536 individuals per swarm went from 500–560 µs to 290–300 µs (alternating
/// runs of the bench's peers; 64 ahead gained half of that, 512 no more).
const PREFETCH_AHEAD: usize = 256;
/// Individuals per 64-byte cache line: one request per line.
const PER_LINE: usize = 64 / std::mem::size_of::<Individual>();

/// Prefetch hints (x86's `_MM_HINT_ET0`, PREFETCHW, and `_MM_HINT_T0`).
const FOR_WRITE: i32 = 7;
const FOR_READ: i32 = 3;
#[cfg(target_arch = "x86_64")]
const _: () = assert!(
    FOR_WRITE == std::arch::x86_64::_MM_HINT_ET0 && FOR_READ == std::arch::x86_64::_MM_HINT_T0
);

/// Asks for the cache line at `p` (a hint only; none where the architecture has none).
#[inline(always)]
fn prefetch<const HINT: i32>(p: *const Individual) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and does not change memory.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<HINT>(p.cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Copies the positions out of a state's payload (see [`columns_from`]).
pub fn positions_from(payload: &[Individual], into: &mut SwarmPositions) {
    columns_from(payload, into, |p| (p.x, p.y));
}

/// Copies the velocities out of a state's payload (see [`columns_from`]).
pub fn velocities_from(payload: &[Individual], into: &mut SwarmPositions) {
    columns_from(payload, into, |p| (p.vx, p.vy));
}

/// Copies two columns of a state's payload into `into`, in one pass: a large state does not
/// fit in the cache, and a pass per column read it from memory twice.
fn columns_from(
    payload: &[Individual],
    into: &mut SwarmPositions,
    pick: impl Fn(&Individual) -> (f64, f64),
) {
    let n = payload.len();
    into.xs.resize(n, 0.0);
    into.ys.resize(n, 0.0);
    let columns = into.xs.iter_mut().zip(into.ys.iter_mut());
    for (i, ((x, y), p)) in columns.zip(payload).enumerate() {
        if i % PER_LINE == 0 && i + PREFETCH_AHEAD < n {
            prefetch::<FOR_READ>(&payload[i + PREFETCH_AHEAD]);
        }
        (*x, *y) = pick(p);
    }
}

/// [`receive_label`] that hands the sample's header and payload to `read` (called at most
/// once, only for the sample labelled `label`) instead of copying the positions.
pub fn receive_label_with(
    sub: &StateSubscriber,
    k: usize,
    label: u64,
    read: impl FnOnce(&StateHeader, &[Individual]),
) -> Result<Option<StateHeader>, Failure> {
    loop {
        let Some(sample) = sub
            .receive()
            .or_runtime_with(|| format!("cannot read swarm {k}"))?
        else {
            return Ok(None);
        };
        let round = sample.user_header().round;
        if round < label {
            continue;
        }
        if round > label {
            return Err(Failure::runtime(format!(
                "error: swarm {k} published state {round} while state {label} was awaited: a state was lost"
            )));
        }
        read(sample.user_header(), sample.payload());
        return Ok(Some(*sample.user_header()));
    }
}

/// Reads the next state sample of swarm `k`, whatever its label, handing its header and
/// payload to `read`; None when nothing is pending (a `latest` agent takes every state its
/// peers publish, in order).
pub fn receive_next(
    sub: &StateSubscriber,
    k: usize,
    read: impl FnOnce(&StateHeader, &[Individual]),
) -> Result<Option<StateHeader>, Failure> {
    let Some(sample) = sub
        .receive()
        .or_runtime_with(|| format!("cannot read swarm {k}"))?
    else {
        return Ok(None);
    };
    read(sample.user_header(), sample.payload());
    Ok(Some(*sample.user_header()))
}
