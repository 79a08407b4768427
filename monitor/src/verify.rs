//! The monitor's own judgement of a step: what it computes from the published positions, and
//! which claims of the agents it contradicts.
//!
//! At every step it logs, from the positions alone:
//! - each sample against its agent's digest of the state it holds (a changed bit on the way);
//! - every swarm's centroid and T_k (O(N));
//! - every collision-set minimum and edge gap, exactly, by [`lbcs::clearance`] (O(N log N));
//! - every `verify_every` steps and at the last step, the whole model (O(N²)): S_k and every
//!   velocity.
//!
//! Each is compared bit for bit with what the agent published: the monitor runs the same
//! arithmetic in the same order (`Model::centre`, the model's `half_gap`, `Model::evaluate`),
//! so a fault-free run agrees exactly and any difference is a wrong claim. What is logged is
//! the monitor's own result wherever it has one; only S_k between two full evaluations is the
//! agents' (checked at the next full one).

use lbcs::clearance::{Clearance, SetMinima};
use lbcs::model::{Evaluation, Model, SwarmEval, SwarmPositions};
use lbcs::protocol::{StateHeader, positions_digest};
use lbcs::rundir::{Mismatch, json_number};
use lbcs::split::Split;
use serde_json::{Value, json};

/// A step as the monitor judges it.
pub struct Verified {
    /// What is logged: the monitor's own values, the agents' S_k between full evaluations.
    pub eval: Evaluation,
    pub mismatches: Vec<Mismatch>,
}

/// What the agents published about a step: the positions' own samples (their digests) and
/// the samples that carry the evaluation at those positions.
pub struct Published<'p> {
    pub positions: &'p [SwarmPositions],
    pub digests: &'p [u64],
    pub evaluation: &'p [StateHeader],
    pub velocities: &'p [SwarmPositions],
}

pub struct Verifier<'a> {
    model: &'a Model,
    clearance: Clearance,
    /// The CPUs the large checks are shared among (see [`lbcs::split`]).
    split: Split,
    verify_every: u64,
    /// Off only in benchmarks (`--trust-agents`): the agents' headers are logged as they are.
    checks: bool,
    /// The last step's evaluation, handed back once logged: its vectors hold the next
    /// step's, so judging a step allocates nothing.
    spare: Option<Evaluation>,
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn hex(v: u64) -> Value {
    json!(format!("{v:016x}"))
}

impl<'a> Verifier<'a> {
    pub fn new(model: &'a Model, verify_every: u64) -> Self {
        let split = Split::across_cpus();
        Verifier {
            model,
            clearance: Clearance::new().split_by(split),
            split,
            verify_every: verify_every.max(1),
            checks: true,
            spare: None,
        }
    }

    /// A verifier that logs the agents' own account of every step as it is, O(N) and
    /// checking nothing: what the monitor did before it had checks of its own, kept for the
    /// benchmark that prices them (`lbcs-monitor --trust-agents`).
    pub fn trusting(self) -> Self {
        Verifier {
            checks: false,
            ..self
        }
    }

    /// Judges step `step` from what was published about it (`last`: the run ends there).
    pub fn verify(&mut self, step: u64, published: &Published, last: bool) -> Verified {
        if !self.checks {
            return Verified {
                eval: from_headers(self.model, published),
                mismatches: Vec::new(),
            };
        }
        let mut mismatches = self.digests(published.positions, published.digests);
        let positions = published.positions;
        let full = (last || step.is_multiple_of(self.verify_every))
            .then(|| self.model.evaluate_split(positions, self.split));
        let minima = self.clearance.minima(self.model, positions);
        let (mut swarms, mut velocities) = self.spare_vectors();
        for (k, header) in published.evaluation.iter().enumerate() {
            let centre = self.model.centre(k, &positions[k]);
            let claimed = header.previous_eval(centre.centroid);
            let own = SwarmEval {
                centroid: centre.centroid,
                t: centre.t,
                s: full.as_ref().map_or(claimed.s, |f| f.swarms[k].s),
                min_q: minima[k].min_q,
                min_w: minima[k].min_w,
                min_o: minima[k].min_o,
                gap_q: minima[k].gap_q,
                gap_w: minima[k].gap_w,
                gap_o: minima[k].gap_o,
            };
            compare(k, &claimed, &own, &mut mismatches);
            if let Some(f) = &full {
                compare_velocities(
                    k,
                    &published.velocities[k],
                    &f.velocities[k],
                    &mut mismatches,
                );
            }
            swarms.push(own);
        }
        velocities.resize_with(published.velocities.len(), SwarmPositions::default);
        for (mine, theirs) in velocities.iter_mut().zip(published.velocities) {
            mine.clone_from(theirs);
        }
        Verified {
            eval: self.model.evaluation_of(swarms, Vec::new(), velocities),
            mismatches,
        }
    }

    /// Takes back a step's evaluation once it is logged, for the next step's vectors.
    pub fn recycle(&mut self, verified: Verified) {
        self.spare = Some(verified.eval);
    }

    /// The per-swarm evaluations and velocities of the last step, emptied, to fill again.
    fn spare_vectors(&mut self) -> (Vec<SwarmEval>, Vec<SwarmPositions>) {
        match self.spare.take() {
            Some(Evaluation {
                mut swarms,
                velocities,
                ..
            }) => {
                swarms.clear();
                (swarms, velocities)
            }
            None => (Vec::new(), Vec::new()),
        }
    }

    /// Judges a step no agent evaluates (the run ends there): the monitor's own evaluation,
    /// and the samples against their digests.
    pub fn evaluate(&mut self, positions: &[SwarmPositions], digests: &[u64]) -> Verified {
        let mismatches = if self.checks {
            self.digests(positions, digests)
        } else {
            Vec::new()
        };
        Verified {
            eval: self.model.evaluate_split(positions, self.split),
            mismatches,
        }
    }

    fn digests(&self, positions: &[SwarmPositions], digests: &[u64]) -> Vec<Mismatch> {
        let mut out = Vec::new();
        for (k, (pos, &claimed)) in positions.iter().zip(digests).enumerate() {
            let found = positions_digest(pos);
            if found != claimed {
                out.push(Mismatch {
                    swarm: k,
                    quantity: "positions",
                    claimed: hex(claimed),
                    found: hex(found),
                });
            }
        }
        out
    }
}

/// Every claimed field of swarm `k`'s evaluation that differs from the monitor's.
fn compare(k: usize, claimed: &SwarmEval, own: &SwarmEval, out: &mut Vec<Mismatch>) {
    let sets = SetMinima::of(claimed).named().into_iter();
    let own_sets = SetMinima::of(own).named().into_iter();
    let fields = [("T", claimed.t, own.t), ("S", claimed.s, own.s)]
        .into_iter()
        .chain(sets.zip(own_sets).map(|((name, a), (_, b))| (name, a, b)));
    for (quantity, a, b) in fields {
        if !same(a, b) {
            out.push(Mismatch {
                swarm: k,
                quantity,
                claimed: json_number(a),
                found: json_number(b),
            });
        }
    }
}

/// The first individual of swarm `k` whose published velocity is not the model's.
fn compare_velocities(
    k: usize,
    claimed: &SwarmPositions,
    own: &SwarmPositions,
    out: &mut Vec<Mismatch>,
) {
    let pairs = claimed.vectors().zip(own.vectors()).enumerate();
    let first = pairs
        .into_iter()
        .find(|(_, (a, b))| !same(a.x, b.x) || !same(a.y, b.y));
    if let Some((i, (a, b))) = first {
        out.push(Mismatch {
            swarm: k,
            quantity: "velocity",
            claimed: json!({"id": i, "vx": json_number(a.x), "vy": json_number(a.y)}),
            found: json!({"id": i, "vx": json_number(b.x), "vy": json_number(b.y)}),
        });
    }
}

/// The agents' own account of the step, believed (benchmarks only).
fn from_headers(model: &Model, published: &Published) -> Evaluation {
    let swarms = published
        .evaluation
        .iter()
        .enumerate()
        .map(|(k, h)| h.previous_eval(model.centre(k, &published.positions[k]).centroid))
        .collect();
    model.evaluation_of(swarms, Vec::new(), published.velocities.to_vec())
}
