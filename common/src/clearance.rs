//! The collision-set minima of a configuration found from its positions alone, in about
//! O(N log N): the monitor's own check of what every agent claims about its swarm.
//!
//! For each swarm k it finds the smallest Q within k, the smallest W to every other swarm,
//! the smallest O to every obstacle, and the edge gaps they give — the fields of
//! [`SwarmEval`] that [`Model::eval_swarm`] computes over all N² pairs. Each swarm's
//! individuals go into a k-d tree; each individual asks the trees for its nearest
//! partners, and a subtree is skipped only when its bounding box proves that none of its
//! points can lower a minimum found so far.
//!
//! **Exact, not approximate.** Every pair that is looked at is valued with the model's own
//! [`half_gap`], so the values are the model's bits; a minimum is a minimum whatever order
//! the pairs come in; and an edge gap is a monotone function of its pair's value
//! (`edge_gap`), so the smallest gap over pairs is the gap of the smallest value. The
//! pruning bounds carry a margin far above round-off, so a rounding error can only make the
//! search look at a few more points, never skip the minimum. The tests compare every
//! field with `Model::evaluate` bit for bit.
//!
//! Non-finite positions are left out: the model's minima are NaN-blind (a NaN value never
//! wins), and a pair with an infinite coordinate values +∞ or NaN, which never wins either.

use crate::model::{Model, SwarmEval, SwarmPositions, edge_gap, half_gap};
use crate::split::Split;
use nalgebra::Point2;

/// Points per leaf of a tree: small enough that a leaf is cheap to scan, large enough that
/// the tree stays shallow.
const LEAF: usize = 8;

/// Relative margin of the pruning bounds: a box is skipped only when its lower bound on d²
/// exceeds the bound by this much (round-off in d² is a few ulps, about 1e-16).
const MARGIN: f64 = 1e-9;

/// The minima of one swarm, as [`SwarmEval`] names them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetMinima {
    pub min_q: f64,
    pub min_w: f64,
    pub min_o: f64,
    pub gap_q: f64,
    pub gap_w: f64,
    pub gap_o: f64,
}

impl SetMinima {
    const NONE: SetMinima = SetMinima {
        min_q: f64::INFINITY,
        min_w: f64::INFINITY,
        min_o: f64::INFINITY,
        gap_q: f64::INFINITY,
        gap_w: f64::INFINITY,
        gap_o: f64::INFINITY,
    };

    /// The same six fields of an evaluation, to compare with.
    pub fn of(eval: &SwarmEval) -> SetMinima {
        SetMinima {
            min_q: eval.min_q,
            min_w: eval.min_w,
            min_o: eval.min_o,
            gap_q: eval.gap_q,
            gap_w: eval.gap_w,
            gap_o: eval.gap_o,
        }
    }

    /// The fields by name, in the order of the logs.
    pub fn named(&self) -> [(&'static str, f64); 6] {
        [
            ("min_q", self.min_q),
            ("min_w", self.min_w),
            ("min_o", self.min_o),
            ("gap_q", self.gap_q),
            ("gap_w", self.gap_w),
            ("gap_o", self.gap_o),
        ]
    }
}

/// `min` as the model takes it (a NaN never wins).
fn min_blind(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Bounds {
    const EMPTY: Bounds = Bounds {
        lo: [f64::INFINITY; 2],
        hi: [f64::NEG_INFINITY; 2],
    };

    fn add(&mut self, p: [f64; 2]) {
        for (a, &v) in p.iter().enumerate() {
            self.lo[a] = self.lo[a].min(v);
            self.hi[a] = self.hi[a].max(v);
        }
    }

    /// The smallest squared distance from `p` to the box (0 inside).
    fn dist2(&self, p: [f64; 2]) -> f64 {
        let mut d2 = 0.0;
        for (a, &v) in p.iter().enumerate() {
            let d = (self.lo[a] - v).max(v - self.hi[a]).max(0.0);
            d2 += d * d;
        }
        d2
    }

    /// The smallest squared distance between two boxes.
    fn dist2_to(&self, other: &Bounds) -> f64 {
        let mut d2 = 0.0;
        for a in 0..2 {
            let d = (self.lo[a] - other.hi[a])
                .max(other.lo[a] - self.hi[a])
                .max(0.0);
            d2 += d * d;
        }
        d2
    }
}

/// A node of a tree: its box and its points `start..end` of the tree's arrays; an inner node
/// has its two children at `left` and `left + 1`.
#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Bounds,
    start: usize,
    end: usize,
    left: usize,
}

/// A static k-d tree of one swarm's finite points.
#[derive(Debug, Default)]
struct Tree {
    /// The points, each with its index in its swarm, in tree order.
    points: Vec<([f64; 2], usize)>,
    nodes: Vec<Node>,
}

impl Tree {
    fn rebuild(&mut self, pos: &SwarmPositions) {
        self.points.clear();
        self.nodes.clear();
        for (i, (&x, &y)) in pos.xs.iter().zip(&pos.ys).enumerate() {
            if x.is_finite() && y.is_finite() {
                self.points.push(([x, y], i));
            }
        }
        if !self.points.is_empty() {
            self.nodes.push(self.node(0, self.points.len()));
            self.split(0);
        }
    }

    fn node(&self, start: usize, end: usize) -> Node {
        let mut bounds = Bounds::EMPTY;
        for &(p, _) in &self.points[start..end] {
            bounds.add(p);
        }
        Node {
            bounds,
            start,
            end,
            left: 0,
        }
    }

    /// Splits node `n` at the median of its wider side, and its children in turn.
    fn split(&mut self, n: usize) {
        let Node {
            bounds, start, end, ..
        } = self.nodes[n];
        if end - start <= LEAF {
            return;
        }
        let axis = usize::from(bounds.hi[1] - bounds.lo[1] > bounds.hi[0] - bounds.lo[0]);
        let mid = start + (end - start) / 2;
        self.points[start..end]
            .select_nth_unstable_by(mid - start, |a, b| a.0[axis].total_cmp(&b.0[axis]));
        let left = self.nodes.len();
        self.nodes[n].left = left;
        let (l, r) = (self.node(start, mid), self.node(mid, end));
        self.nodes.push(l);
        self.nodes.push(r);
        self.split(left);
        self.split(left + 1);
    }

    fn bounds(&self) -> Option<&Bounds> {
        self.nodes.first().map(|n| &n.bounds)
    }

    /// The smallest `half_gap(p, q, contact)` over the tree's points q (but the one whose
    /// id is `skip`), folded into `best`. Subtrees whose box cannot hold a value below
    /// `best` are skipped.
    fn nearest(&self, p: [f64; 2], skip: Option<usize>, contact: f64, best: &mut f64) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack = [0usize; 64];
        let mut depth = 1;
        let at = Point2::new(p[0], p[1]);
        while depth > 0 {
            depth -= 1;
            let node = self.nodes[stack[depth]];
            if !could_beat(node.bounds.dist2(p), contact, *best) {
                continue;
            }
            if node.end - node.start <= LEAF {
                for &(q, id) in &self.points[node.start..node.end] {
                    if Some(id) != skip {
                        *best = min_blind(*best, half_gap(at, Point2::new(q[0], q[1]), contact));
                    }
                }
                continue;
            }
            // The nearer child last, so it is searched first.
            let (a, b) = (node.left, node.left + 1);
            let (near, far) = if self.nodes[a].bounds.dist2(p) <= self.nodes[b].bounds.dist2(p) {
                (a, b)
            } else {
                (b, a)
            };
            stack[depth] = far;
            stack[depth + 1] = near;
            depth += 2;
        }
    }
}

/// Whether a pair at squared distance ≥ `d2` could give a value below `best`:
/// ½ d² − ½ c² < best, with a margin for round-off.
fn could_beat(d2: f64, contact: f64, best: f64) -> bool {
    if best.is_nan() || best == f64::INFINITY {
        return true;
    }
    let bound = 2.0 * best + contact * contact;
    d2 <= bound + MARGIN * (bound.abs() + contact * contact)
}

/// The search, with its trees kept from one configuration to the next.
#[derive(Debug, Default)]
pub struct Clearance {
    trees: Vec<Tree>,
    /// The pairs of swarms of the last step, by distance (reused: the monitor asks every step).
    pairs: Vec<(f64, usize, usize)>,
    /// The threads its searches run on (see [`Clearance::split_by`]).
    split: Split,
}

impl Clearance {
    pub fn new() -> Self {
        Clearance::default()
    }

    /// A search whose trees are searched on the threads of `split`.
    pub fn split_by(self, split: Split) -> Self {
        Clearance { split, ..self }
    }

    /// Every swarm's minima at `all`, the same bits as [`Model::evaluate`] gives.
    pub fn minima(&mut self, model: &Model, all: &[SwarmPositions]) -> Vec<SetMinima> {
        self.trees.resize_with(all.len(), Tree::default);
        for (tree, pos) in self.trees.iter_mut().zip(all) {
            tree.rebuild(pos);
        }
        let mut out = vec![SetMinima::NONE; all.len()];
        for (k, minima) in out.iter_mut().enumerate() {
            let r = model.swarms[k].radius;
            minima.min_q = self.smallest(k, k, 2.0 * r, f64::INFINITY);
            minima.gap_q = edge_gap(minima.min_q, 2.0 * r);
            (minima.min_o, minima.gap_o) = obstacles(model, k, &all[k]);
        }
        let mut pairs = std::mem::take(&mut self.pairs);
        self.between_swarms(model, &mut out, &mut pairs);
        self.pairs = pairs;
        out
    }

    /// The smallest value between the points of swarm `a` and those of swarm `b` (pairs
    /// within one swarm when `a == b`) below `best`, else `best`.
    ///
    /// The points of `a` may search in parts, on the threads of the clearance's [`Split`]:
    /// each part's minimum is exact, so their minimum is the same value.
    fn smallest(&self, a: usize, b: usize, contact: f64, best: f64) -> f64 {
        let (from, into) = (&self.trees[a], &self.trees[b]);
        let Some(into_bounds) = into.bounds() else {
            return best;
        };
        let search = |part: std::ops::Range<usize>| {
            let mut best = best;
            for &(p, id) in &from.points[part] {
                if could_beat(into_bounds.dist2(p), contact, best) {
                    into.nearest(p, (a == b).then_some(id), contact, &mut best);
                }
            }
            best
        };
        let parts = self.split.map(from.points.len(), |_| 1, search);
        parts.into_iter().fold(best, min_blind)
    }

    /// W and its gaps: every pair of swarms, unless their boxes show that neither swarm's
    /// minima could fall. Nearer pairs of swarms go first, so the bounds tighten early.
    fn between_swarms(
        &self,
        model: &Model,
        out: &mut [SetMinima],
        pairs: &mut Vec<(f64, usize, usize)>,
    ) {
        pairs.clear();
        for k in 0..out.len() {
            for l in k + 1..out.len() {
                if let (Some(bk), Some(bl)) = (self.trees[k].bounds(), self.trees[l].bounds()) {
                    pairs.push((bk.dist2_to(bl), k, l));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        for &(d2, k, l) in pairs.iter() {
            let rsum = model.swarms[k].radius + model.swarms[l].radius;
            let helps =
                |m: &SetMinima| could_beat(d2, rsum, m.min_w) || could_beat_gap(d2, rsum, m.gap_w);
            if !helps(&out[k]) && !helps(&out[l]) {
                continue;
            }
            // The smaller swarm asks the larger one's tree.
            let (from, into) = if self.trees[k].points.len() <= self.trees[l].points.len() {
                (k, l)
            } else {
                (l, k)
            };
            let w = self.smallest(from, into, rsum, f64::INFINITY);
            for m in [k, l] {
                out[m].min_w = min_blind(out[m].min_w, w);
                out[m].gap_w = min_blind(out[m].gap_w, edge_gap(w, rsum));
            }
        }
    }
}

/// Whether a pair at squared distance ≥ `d2` could give an edge gap below `best`.
fn could_beat_gap(d2: f64, rsum: f64, best: f64) -> bool {
    if best.is_nan() || best == f64::INFINITY {
        return true;
    }
    let reach = (best + rsum).max(0.0);
    d2 <= reach * reach * (1.0 + MARGIN) + MARGIN
}

/// O and its gap for swarm `k`: obstacles are few, so every individual against every
/// obstacle, as the model does.
fn obstacles(model: &Model, k: usize, pos: &SwarmPositions) -> (f64, f64) {
    let r = model.swarms[k].radius;
    let (mut min_o, mut gap_o) = (f64::INFINITY, f64::INFINITY);
    for ob in &model.obstacles {
        let rsum = r + ob.radius;
        let centre = Point2::from(ob.center);
        let this = pos
            .points()
            .map(|p| half_gap(p, centre, rsum))
            .fold(f64::INFINITY, min_blind);
        min_o = min_blind(min_o, this);
        gap_o = min_blind(gap_o, edge_gap(this, rsum));
    }
    (min_o, gap_o)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Gains, Obstacle, SwarmParams};
    use nalgebra::Vector2;

    /// A small deterministic generator (xorshift), so the test needs no crate.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn model(counts: &[usize], radii: &[f64], obstacles: usize) -> Model {
        let swarms = counts
            .iter()
            .zip(radii)
            .map(|(&count, &radius)| SwarmParams {
                count,
                radius,
                target: Vector2::new(50.0, 50.0),
                target_radius: 0.5,
                gains: Gains::PAPER,
            })
            .collect();
        let obstacles = (0..obstacles)
            .map(|i| Obstacle {
                center: Vector2::new(10.0 + 7.0 * i as f64, 20.0),
                radius: 1.5,
            })
            .collect();
        Model::new(swarms, obstacles)
    }

    fn positions(
        rng: &mut Rng,
        counts: &[usize],
        spread: f64,
        offsets: &[f64],
    ) -> Vec<SwarmPositions> {
        counts
            .iter()
            .zip(offsets)
            .map(|(&n, &off)| SwarmPositions {
                xs: (0..n).map(|_| off + spread * rng.next()).collect(),
                ys: (0..n).map(|_| spread * rng.next()).collect(),
            })
            .collect()
    }

    fn assert_same_bits(model: &Model, all: &[SwarmPositions]) {
        assert_same_bits_split(model, all, Split::NONE);
    }

    fn assert_same_bits_split(model: &Model, all: &[SwarmPositions], split: Split) {
        let want = model.evaluate(all);
        let got = Clearance::new().split_by(split).minima(model, all);
        for (k, (w, g)) in want.swarms.iter().zip(&got).enumerate() {
            for ((name, a), (_, b)) in SetMinima::of(w).named().iter().zip(g.named()) {
                assert!(
                    a.to_bits() == b.to_bits(),
                    "swarm {k} {name}: model {a:e}, search {b:e}"
                );
            }
        }
    }

    /// Swarm sizes, radii, obstacles, the side of the square the points fill, and each
    /// swarm's offset along x.
    type Case<'a> = (&'a [usize], &'a [f64], usize, f64, &'a [f64]);

    #[test]
    fn the_minima_are_the_models_bits() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let cases: [Case; 6] = [
            (&[8, 8], &[0.5, 0.5], 0, 15.0, &[0.0, 45.0]),
            (&[8, 8], &[0.5, 0.5], 2, 60.0, &[0.0, 0.0]),
            (
                &[200, 150, 90],
                &[0.3, 0.5, 0.8],
                3,
                40.0,
                &[0.0, 5.0, 30.0],
            ),
            (&[1, 5, 64], &[0.5, 0.2, 0.4], 1, 10.0, &[0.0, 100.0, 3.0]),
            (&[300], &[0.1], 0, 5.0, &[0.0]),
            // Overlapping disks: negative values and gaps.
            (&[40, 40], &[1.0, 2.0], 2, 4.0, &[0.0, 1.0]),
        ];
        for (counts, radii, obs, spread, offsets) in cases {
            let m = model(counts, radii, obs);
            for _ in 0..5 {
                assert_same_bits(&m, &positions(&mut rng, counts, spread, offsets));
            }
        }
    }

    #[test]
    fn a_search_split_among_threads_gives_the_same_bits() {
        let mut rng = Rng(0x2545_f491_4f6c_dd1d);
        let counts = [1500, 1100];
        let m = model(&counts, &[0.5, 0.4], 1);
        for threads in [2, 3] {
            let all = positions(&mut rng, &counts, 400.0, &[0.0, 150.0]);
            assert_same_bits_split(&m, &all, Split::of(threads));
        }
    }

    #[test]
    fn coincident_and_non_finite_points_are_handled_as_the_model_does() {
        let m = model(&[4, 3], &[0.5, 0.5], 1);
        let mut all = vec![
            SwarmPositions {
                xs: vec![1.0, 1.0, 5.0, 9.0],
                ys: vec![2.0, 2.0, 5.0, 1.0],
            },
            SwarmPositions {
                xs: vec![3.0, 3.0, 30.0],
                ys: vec![2.0, 2.0, 30.0],
            },
        ];
        assert_same_bits(&m, &all);
        all[0].xs[2] = f64::NAN;
        all[1].ys[2] = f64::INFINITY;
        assert_same_bits(&m, &all);
    }
}
